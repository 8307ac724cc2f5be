"""The boom algorithm on rendered stereo pairs of the boom scenario."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.feature_measurement import UNOBSERVED_VARIANCE_RAD2
from capturekit.core.camera.noise import add_noise, frame_rng
from capturekit.core.spatial.frames import transform
from capturekit.core.target.features import feature_named
from capturekit.io.scenario_file import load_scenario
from capturekit.vision.features.interface import (
    algorithms_for,
    feature_context,
    get_feature_algorithm,
)
from capturekit.vision.features.views import (
    FeatureViewConfig,
    FeatureViewpoint,
    feature_error,
    sample_views,
    view_scene,
)
from tests.conftest import REPO

pytest.importorskip("moderngl")
pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def scene():
    from capturekit.render.renderer import Renderer

    sc = load_scenario(REPO / "pipelines" / "boom.toml")
    feature = feature_named(sc.target, "antenna_boom")
    first, views = sample_views(sc, feature, FeatureViewConfig(per_bin=1))
    renderer = Renderer(sc)
    yield {"sc": sc, "feature": feature, "first": first, "view": views[0], "renderer": renderer}
    renderer.release()


def viewpoint(scene, range_m, azimuth_deg, tilt_deg=15.0, roll_deg=0.0, move=(0.0, 0.0, 0.0)):
    """The boom across the line of sight at ``range_m`` (its point 70 % of the way from the
    root there), its axis at ``azimuth_deg`` in the image plane (0: Σ_R1's +y, the images'
    right) turned ``tilt_deg`` towards the rig, rolled ``roll_deg``; the Sun on its face
    and on the rod's side facing the rig."""
    base = scene["view"]
    d = np.array([1.0, 0.0, 0.0])
    az, tilt = math.radians(azimuth_deg), math.radians(tilt_deg)
    across = np.array([0.0, math.cos(az), math.sin(az)])
    z = math.cos(tilt) * across - math.sin(tilt) * d
    x0 = -d - (-d @ z) * z
    x0 /= np.linalg.norm(x0)
    R = (
        np.column_stack([x0, np.cross(z, x0), z])
        @ Rotation.from_rotvec([0.0, 0.0, math.radians(roll_deg)]).as_matrix()
    )
    length = scene["feature"].dimensions.length
    T_r1_from_feature = transform(R, range_m * d - 0.7 * length * z + np.asarray(move))
    T_bf = scene["feature"].T_body_from_feature(scene["sc"].target.body_size)
    T_o2_from_r1 = base.T_o2_from_target @ T_bf @ np.linalg.inv(base.T_r1_from_feature)
    sun = T_o2_from_r1[:3, :3] @ (z - d + np.array([0.0, 0.0, -0.3]))
    return replace(
        base,
        T_r1_from_feature=T_r1_from_feature,
        T_o2_from_target=T_o2_from_r1 @ T_r1_from_feature @ np.linalg.inv(T_bf),
        sun_direction_o2=sun / np.linalg.norm(sun),
    )


def render(scene, vp: FeatureViewpoint, seed=1):
    r = scene["renderer"]
    r.set_sun_direction(vp.sun_direction_o2)
    state = view_scene(scene["first"], vp)
    return [
        add_noise(r.render_state(state, cam), scene["sc"].noise, frame_rng(seed, 0, c))
        for c, cam in enumerate(("base_left", "base_right"))
    ]


def algorithm(scene):
    ctx = feature_context(scene["sc"], true_calibration(scene["sc"]), "antenna_boom")
    return get_feature_algorithm("boom")(ctx)


def test_boom_is_registered_for_the_boom():
    assert algorithms_for("boom") == ["boom"]


@pytest.mark.parametrize(
    ("range_m", "azimuth_deg", "roll_deg"),
    [(2.0, 20.0, 90.0), (2.5, 60.0, 90.0), (2.5, 120.0, 0.0), (3.0, 60.0, 0.0)],
)
def test_boom_pose_from_a_rendered_pair(scene, range_m, azimuth_deg, roll_deg):
    vp = viewpoint(scene, range_m, azimuth_deg, roll_deg=roll_deg)
    m = algorithm(scene).measure(*render(scene, vp))
    assert m.ok, m.detail
    e = feature_error(m, vp.T_r1_from_feature)
    assert np.linalg.norm(e[:3]) < 8e-3
    assert math.degrees(np.linalg.norm(e[3:])) < 0.5
    # The roll about the rod is not measured: flagged, with a full turn's variance.
    assert m.unobserved == (False, False, True)
    assert m.covariance[5, 5] == UNOBSERVED_VARIANCE_RAD2
    assert np.all(np.linalg.eigvalsh(m.covariance[:5, :5]) > 0.0)
    # The reported roll: x_F towards the rig; Σ_Cap (o = −x_F) at mid-length on the axis.
    T = m.T_r1_from_feature
    centre = T[:3, 3] + 0.75 * T[:3, 2]
    assert T[:3, 0] @ (np.zeros(3) - centre) > 0.0
    np.testing.assert_allclose(m.T_r1_from_cap[:3, 3], centre, atol=1e-9)
    np.testing.assert_allclose(m.T_r1_from_cap[:3, 1], -T[:3, 0], atol=1e-12)


def test_the_reversed_boom_is_rejected_by_its_bus(scene):
    """The rod alone cannot tell its root from its tip: reversed (the same segment, the
    root at the tip), its bus falls where the images have none, and the algorithm turns
    it round; a rod ending 0.4 m short of its tip is no fit (the rod goes on past it)."""
    from capturekit.vision.features import boom
    from capturekit.vision.features.ring_fit import RingPose

    vp = viewpoint(scene, 2.5, 60.0, roll_deg=90.0)
    images = tuple(render(scene, vp))
    alg = algorithm(scene)
    T = vp.T_r1_from_feature
    length = alg.model.length
    truth = RingPose(T[:3, 3], T[:3, 2])
    reversed_ = RingPose(T[:3, 3] + length * T[:3, 2], -T[:3, 2])
    assert boom.bus_support(alg, images, truth) >= boom.MIN_BUS_SUPPORT
    assert (
        boom.bus_support(alg, images, reversed_)
        <= boom.bus_support(alg, images, truth) - boom.MIN_BUS_MARGIN
    )
    # Reversed, its "tip" is the root against the bus (no free end there), or, where the
    # fit passes, its bus turns it round.
    for start in (truth, reversed_):
        fit = alg._refine(images, start)
        if fit is None:
            assert start is reversed_
            continue
        chosen, why = alg._direction(images, [fit])
        assert chosen is not None, why
        assert chosen.pose.axis @ T[:3, 2] > 0.999
        assert np.linalg.norm(chosen.pose.origin - T[:3, 3]) < 0.01
    short = RingPose(T[:3, 3] - 0.4 * T[:3, 2], T[:3, 2])
    refit = alg._refine(images, short)
    assert refit is None or np.linalg.norm(refit.pose.origin - T[:3, 3]) < 0.02


def test_a_boom_along_the_baseline_is_no_pose(scene):
    """Along the baseline the two cameras' tangent planes are alike: the depth along the
    rod is not observed, and no pose comes (not a wrong one)."""
    vp = viewpoint(scene, 2.0, 0.0, tilt_deg=10.0)
    m = algorithm(scene).measure(*render(scene, vp))
    assert not m.ok


def test_tracking_follows_without_a_detection(scene):
    alg = algorithm(scene)
    first = alg.measure(*render(scene, viewpoint(scene, 2.5, 60.0, roll_deg=90.0)))
    assert first.ok and "detect" in first.timings_ms, first.detail
    vp = viewpoint(scene, 2.5, 60.2, roll_deg=90.0, move=np.array([0.004, 0.003, -0.002]))
    m = alg.measure(*render(scene, vp, seed=2))
    assert m.ok and "detect" not in m.timings_ms, m.detail
    assert np.linalg.norm(feature_error(m, vp.T_r1_from_feature)[:3]) < 8e-3


def test_bad_pairs_give_no_pose(scene):
    left, _right = render(scene, viewpoint(scene, 2.5, 60.0, roll_deg=90.0))
    rng = np.random.default_rng(0)
    blank = np.zeros_like(left)
    noise = rng.integers(0, 256, left.shape, dtype=np.uint8)
    for pair in ((blank, blank), (noise, noise), (left, left), (left, blank)):
        m = algorithm(scene).measure(*pair)
        assert not m.ok, m.detail
        assert np.isnan(m.T_r1_from_feature).all() and np.isnan(m.covariance).all()
