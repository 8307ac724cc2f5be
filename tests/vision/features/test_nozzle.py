"""The nozzle algorithm on rendered stereo pairs of the nozzle scenario."""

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

    sc = load_scenario(REPO / "pipelines" / "nozzle.toml")
    feature = feature_named(sc.target, "apogee_nozzle")
    first, views = sample_views(sc, feature, FeatureViewConfig(per_bin=1))
    renderer = Renderer(sc)
    yield {"sc": sc, "feature": feature, "first": first, "view": views[0], "renderer": renderer}
    renderer.release()


def viewpoint(scene, range_m, tilt_deg, azimuth_deg=0.0, move=(0.0, 0.0, 0.0)):
    """The nozzle ahead of the rig at ``range_m``, its axis tilted from the line of sight
    by ``tilt_deg`` towards ``azimuth_deg`` (0: Σ_R1's +y), the Sun on its face."""
    base = scene["view"]
    d = np.array([1.0, 0.0, 0.0])
    R0 = Rotation.align_vectors([-d], [[0.0, 0.0, 1.0]])[0]
    az = math.radians(azimuth_deg)
    tilt = Rotation.from_rotvec(
        math.radians(tilt_deg) * np.array([0.0, -math.sin(az), math.cos(az)])
    )
    R = (tilt * R0).as_matrix()
    T_r1_from_feature = transform(R, range_m * d + np.asarray(move))
    T_bf = scene["feature"].T_body_from_feature(scene["sc"].target.body_size)
    T_o2_from_r1 = base.T_o2_from_target @ T_bf @ np.linalg.inv(base.T_r1_from_feature)
    sun = T_o2_from_r1[:3, :3] @ (R[:, 2] + 0.5 * np.array([0.0, 0.5, -1.0]))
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
    ctx = feature_context(scene["sc"], true_calibration(scene["sc"]), "apogee_nozzle")
    return get_feature_algorithm("nozzle")(ctx)


def test_nozzle_is_registered_for_the_nozzle():
    assert algorithms_for("nozzle") == ["nozzle"]


# The throat alone fixes the axis (within the cone's 26.6° half-angle), or the limbs too.
@pytest.mark.parametrize(
    ("range_m", "tilt_deg", "azimuth_deg", "limbs"),
    [(2.5, 12.0, 30.0, False), (3.0, 20.0, 200.0, False), (3.0, 34.0, 120.0, True),
     (2.0, 30.0, 45.0, True)],
)  # fmt: skip
def test_nozzle_pose_from_a_rendered_pair(scene, range_m, tilt_deg, azimuth_deg, limbs):
    vp = viewpoint(scene, range_m, tilt_deg, azimuth_deg)
    m = algorithm(scene).measure(*render(scene, vp))
    assert m.ok, m.detail
    e = feature_error(m, vp.T_r1_from_feature)
    assert np.linalg.norm(e[:3]) < 2e-3 * range_m
    assert math.degrees(np.linalg.norm(e[3:])) < 0.3
    assert ("limbs 0 " not in m.detail) == limbs, m.detail
    # The roll about the cone's axis is not measured: flagged, with a full turn's variance.
    assert m.unobserved == (False, False, True)
    assert m.covariance[5, 5] == UNOBSERVED_VARIANCE_RAD2
    assert np.all(m.covariance[5, :5] == 0.0)
    assert np.all(np.linalg.eigvalsh(m.covariance[:5, :5]) > 0.0)
    # The reported roll: x_F along Σ_R1's +z projected on the plane normal to the axis.
    x, z = m.T_r1_from_feature[:3, 0], m.T_r1_from_feature[:3, 2]
    ref = np.array([0.0, 0.0, 1.0]) - z[2] * z
    np.testing.assert_allclose(x, ref / np.linalg.norm(ref), atol=1e-12)
    # Σ_Cap: the throat's centre, on the axis.
    np.testing.assert_allclose(m.T_r1_from_cap[:3, 3], m.T_r1_from_feature[:3, 3], atol=1e-12)


@pytest.mark.parametrize(("tilt_deg", "azimuth_deg"), [(20.0, 200.0), (34.0, 120.0)])
def test_the_rims_mirror_pose_is_rejected(scene, tilt_deg, azimuth_deg):
    """The other pose the rim's image allows fits the rim as well, not the throat or the
    limbs: fitted from it, no pose is verified there."""
    from capturekit.vision.features.nozzle_fit import fit_nozzle, sample_edges
    from capturekit.vision.features.ring import _mirror
    from capturekit.vision.features.ring_fit import RingPose

    vp = viewpoint(scene, 3.0, tilt_deg, azimuth_deg)
    images = tuple(render(scene, vp))
    alg = algorithm(scene)
    T = vp.T_r1_from_feature
    mirror = _mirror(alg.rig, alg.rim, RingPose(T[:3, 3], T[:3, 2]))
    assert mirror is not None and math.degrees(math.acos(mirror.axis @ T[:3, 2])) > 10.0
    pts = sample_edges(images, alg.rig.cams, alg.model, mirror, 2.0)
    fit = fit_nozzle(alg.rig.cams, alg.model, pts, mirror, 3)
    if fit is not None:
        assert not alg._verified(fit)
    # From the truth, the same fit is verified.
    truth = RingPose(T[:3, 3], T[:3, 2])
    pts = sample_edges(images, alg.rig.cams, alg.model, truth, 2.0)
    fit = fit_nozzle(alg.rig.cams, alg.model, pts, truth, 3)
    assert fit is not None and alg._verified(fit)


def test_tracking_follows_without_a_detection(scene):
    alg = algorithm(scene)
    first = alg.measure(*render(scene, viewpoint(scene, 3.0, 20.0, 200.0)))
    assert first.ok and "detect" in first.timings_ms
    vp = viewpoint(scene, 3.0, 20.3, 200.0, move=np.array([0.004, 0.003, -0.002]))
    m = alg.measure(*render(scene, vp, seed=2))
    assert m.ok and "detect" not in m.timings_ms
    assert np.linalg.norm(feature_error(m, vp.T_r1_from_feature)[:3]) < 3e-3


def test_bad_pairs_give_no_pose(scene):
    left, _right = render(scene, viewpoint(scene, 3.0, 20.0, 200.0))
    rng = np.random.default_rng(0)
    blank = np.zeros_like(left)
    noise = rng.integers(0, 256, left.shape, dtype=np.uint8)
    for pair in ((blank, blank), (noise, noise), (left, left), (left, blank)):
        m = algorithm(scene).measure(*pair)
        assert not m.ok, m.detail
        assert np.isnan(m.T_r1_from_feature).all() and np.isnan(m.covariance).all()
