"""The ring algorithm on rendered stereo pairs of the PAF-ring scenario."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.conics import circle_conic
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
from capturekit.vision.features.ring_fit import Camera, circle_conics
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
def ring_scene():
    from capturekit.render.renderer import Renderer

    sc = load_scenario(REPO / "pipelines" / "paf-ring.toml")
    feature = feature_named(sc.target, "paf")
    first, views = sample_views(sc, feature, FeatureViewConfig(per_bin=1))
    renderer = Renderer(sc)
    yield {"sc": sc, "feature": feature, "first": first, "view": views[0], "renderer": renderer}
    renderer.release()


def viewpoint(scene, range_m, tilt_deg, move=(0.0, 0.0, 0.0)):
    """The ring straight ahead of the rig at ``range_m``, its axis tilted about Σ_R1's z."""
    base = scene["view"]
    d = np.array([1.0, 0.0, 0.0])  # Σ_R1's x: the rig's line of sight
    R0 = Rotation.align_vectors([-d], [[0.0, 0.0, 1.0]])[0]
    R = (Rotation.from_rotvec([0.0, 0.0, math.radians(tilt_deg)]) * R0).as_matrix()
    T_r1_from_feature = transform(R, range_m * d + np.asarray(move))
    T_bf = scene["feature"].T_body_from_feature(scene["sc"].target.body_size)
    T_o2_from_r1 = base.T_o2_from_target @ T_bf @ np.linalg.inv(base.T_r1_from_feature)
    sun = T_o2_from_r1[:3, :3] @ (R[:, 2] + 0.3 * np.array([0.0, 0.5, -1.0]))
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
    ctx = feature_context(scene["sc"], true_calibration(scene["sc"]), "paf")
    return get_feature_algorithm("ring")(ctx)


def test_ring_is_registered_for_the_paf_ring():
    assert "ring" in algorithms_for("paf_ring")
    for kind in ("nozzle", "boom", "body_contour"):  # each shipped kind has its own
        assert algorithms_for(kind) == [kind]
    # the support's algorithms have their own registry (vision/algorithms.py)
    assert algorithms_for("triangular_support") == []


@pytest.mark.parametrize(("range_m", "tilt_deg"), [(3.0, 20.0), (5.0, 35.0), (2.0, 10.0)])
def test_ring_pose_from_a_rendered_pair(ring_scene, range_m, tilt_deg):
    vp = viewpoint(ring_scene, range_m, tilt_deg)
    m = algorithm(ring_scene).measure(*render(ring_scene, vp))
    assert m.ok, m.detail
    e = feature_error(m, vp.T_r1_from_feature)
    assert np.linalg.norm(e[:3]) < 3e-3 * range_m / 3.0
    assert math.degrees(np.linalg.norm(e[3:])) < 0.3
    # The roll about the axis is not measured: flagged, with the variance of a full turn.
    assert m.unobserved == (False, False, True)
    assert m.covariance[5, 5] == UNOBSERVED_VARIANCE_RAD2
    assert np.all(m.covariance[5, :5] == 0.0)
    assert np.all(np.linalg.eigvalsh(m.covariance[:5, :5]) > 0.0)
    # The reported roll: x_F along Σ_R1's +z projected on the ring's plane.
    x, z = m.T_r1_from_feature[:3, 0], m.T_r1_from_feature[:3, 2]
    ref = np.array([0.0, 0.0, 1.0]) - z[2] * z
    np.testing.assert_allclose(x, ref / np.linalg.norm(ref), atol=1e-12)
    # Σ_Cap at that roll lies on the lip (its middle radius, half its height out).
    d = ring_scene["feature"].dimensions
    cap = np.linalg.inv(m.T_r1_from_feature) @ m.T_r1_from_cap
    assert np.hypot(*cap[:2, 3]) == pytest.approx(d.outer_radius - 0.5 * d.lip_width, abs=1e-9)
    assert cap[2, 3] == pytest.approx(0.5 * d.lip_height, abs=1e-9)


def test_tracking_follows_without_a_detection(ring_scene):
    alg = algorithm(ring_scene)
    first = alg.measure(*render(ring_scene, viewpoint(ring_scene, 3.0, 20.0)))
    assert first.ok and "detect" in first.timings_ms
    vp = viewpoint(ring_scene, 3.0, 20.3, move=np.array([0.004, 0.003, -0.002]))
    m = alg.measure(*render(ring_scene, vp, seed=2))
    assert m.ok and "detect" not in m.timings_ms
    assert np.linalg.norm(feature_error(m, vp.T_r1_from_feature)[:3]) < 3e-3


def test_bad_pairs_give_no_pose(ring_scene):
    left, _right = render(ring_scene, viewpoint(ring_scene, 3.0, 20.0))
    rng = np.random.default_rng(0)
    blank = np.zeros_like(left)
    noise = rng.integers(0, 256, left.shape, dtype=np.uint8)
    for pair in ((blank, blank), (noise, noise), (left, left), (left, blank)):
        m = algorithm(ring_scene).measure(*pair)
        assert not m.ok, m.detail
        assert np.isnan(m.T_r1_from_feature).all() and np.isnan(m.covariance).all()


def test_vectorized_conics_are_the_circle_conics():
    cal = true_calibration(load_scenario(REPO / "pipelines" / "paf-ring.toml"))
    cams = (Camera.from_projection(cal.C_left), Camera.from_projection(cal.C_right))
    rng = np.random.default_rng(1)
    centres = rng.normal(size=(4, 3)) * 0.3 + [3.0, 0.0, 0.0]
    normals = rng.normal(size=(4, 3)) * 0.3 + [-1.0, 0.0, 0.0]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    radii = np.array([0.597, 0.557])
    Q = circle_conics(cams, centres, normals, radii)
    for v in range(4):
        for k, cam in enumerate(cams):
            for j, r in enumerate(radii):
                q = Q[v, k, j] / np.linalg.norm(Q[v, k, j])
                ref = circle_conic(cam.C, centres[v], normals[v], r)
                np.testing.assert_allclose(q * np.sign(q[2, 2] * ref[2, 2]), ref, atol=1e-9)
