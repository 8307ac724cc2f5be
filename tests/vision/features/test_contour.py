"""The body_contour algorithm on rendered stereo pairs of the far-start scenario (the paper's
target): the right pose accepted at 4–13 m, a wrong model rejected, bad input refused."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.measurement import MeasurementStatus
from capturekit.core.camera.noise import add_noise, frame_rng
from capturekit.core.spatial.frames import transform
from capturekit.io.scenario_file import load_scenario
from capturekit.vision.features.contour_model import BoxModel, BoxPose
from capturekit.vision.features.interface import (
    algorithms_for,
    expected_body_attitude,
    feature_context,
    get_feature_algorithm,
)
from capturekit.vision.features.views import (
    FeatureViewConfig,
    _T_o2_from_r1,
    feature_error,
    sample_views,
    view_info,
    view_scene,
    wrong_position_m,
)
from tests.conftest import REPO

pytest.importorskip("moderngl")
pytest.importorskip("cv2")

FEATURE = "body_contour"


@pytest.fixture(scope="module")
def scene():
    from capturekit.render.renderer import Renderer

    sc = load_scenario(REPO / "pipelines" / "far-start.toml")
    feature = next(f for f in sc.target.features if f.kind == FEATURE)
    first, views = sample_views(sc, feature, FeatureViewConfig(per_bin=1))
    renderer = Renderer(sc)
    yield {"sc": sc, "first": first, "view": views[0], "renderer": renderer, "name": feature.name}
    renderer.release()


def viewpoint(scene, range_m, turn_deg=(8.0, -6.0, 5.0), lateral=(0.0, 0.0), move=None):
    """The bus ``range_m`` ahead of the rig (shifted across by ``lateral`` m), turned from the
    expected attitude by Z-Y-X ``turn_deg``; the Sun behind the chaser, above and to the side:
    the near face and one side lit."""
    sc, base = scene["sc"], scene["view"]
    R = expected_body_attitude(sc) @ Rotation.from_euler("zyx", turn_deg, degrees=True).as_matrix()
    p = np.array([range_m, lateral[0], lateral[1]])
    T = transform(R, p if move is None else p + move)
    T_o2_from_r1 = _T_o2_from_r1(sc, scene["first"])
    sun = T_o2_from_r1[:3, :3] @ np.array([-1.0, 0.45, -0.5])
    return replace(
        base,
        T_r1_from_feature=T,
        T_o2_from_target=T_o2_from_r1 @ T,
        sun_direction_o2=sun / np.linalg.norm(sun),
    )


def render(scene, vp, seed=1, frame=0):
    r = scene["renderer"]
    r.set_sun_direction(vp.sun_direction_o2)
    state = view_scene(scene["first"], vp)
    return [
        add_noise(r.render_state(state, cam), scene["sc"].noise, frame_rng(seed, frame, c))
        for c, cam in enumerate(("base_left", "base_right"))
    ]


def algorithm(scene, sc=None):
    sc = sc or scene["sc"]
    return get_feature_algorithm(FEATURE)(feature_context(sc, true_calibration(sc), scene["name"]))


def test_registered_for_the_body_contour():
    assert "body_contour" in algorithms_for("body_contour")


@pytest.mark.parametrize(
    ("range_m", "turn_deg", "lateral"),
    [
        (4.0, (8.0, -6.0, 5.0), (0.2, -0.1)),
        (8.0, (-12.0, 10.0, -4.0), (-0.5, 0.3)),
        (13.0, (5.0, 12.0, 15.0), (0.8, -0.6)),
    ],
)
def test_right_pose_accepted(scene, range_m, turn_deg, lateral):
    vp = viewpoint(scene, range_m, turn_deg, lateral)
    left, right = render(scene, vp)
    m = algorithm(scene).measure(left, right, view_info(scene["sc"], scene["first"], vp))
    assert m.ok, m.detail
    e = feature_error(m, vp.T_r1_from_feature)
    assert np.linalg.norm(e[:3]) < wrong_position_m(FEATURE, range_m)
    assert np.degrees(np.linalg.norm(e[3:])) < 2.0
    assert not any(m.unobserved)
    C = m.covariance
    assert np.allclose(C, C.T) and np.all(np.linalg.eigvalsh(C) > 0)
    # Nothing to grasp on the bus: no capture frame.
    assert np.all(np.isnan(m.T_r1_from_cap))


@pytest.mark.parametrize("size", [(1.3, 1.3, 1.3), (1.0, 1.0, 1.5), (0.75, 0.75, 0.75)])
def test_wrong_model_rejected(scene, size):
    """The same images measured with a bus of the wrong size: never ok."""
    sc = scene["sc"]
    wrong = replace(sc, target=replace(sc.target, body_size=size))
    for range_m, lateral in ((4.0, (0.2, -0.1)), (8.0, (-0.5, 0.3))):
        vp = viewpoint(scene, range_m, lateral=lateral)
        left, right = render(scene, vp)
        m = algorithm(scene, wrong).measure(left, right, view_info(sc, scene["first"], vp))
        assert not m.ok, (size, range_m, m.detail)
        assert np.all(np.isnan(m.T_r1_from_feature))


def test_too_close_is_out_of_view(scene):
    """At 2 m the 1 m bus, off-centre, leaves the images: said so, no pose."""
    vp = viewpoint(scene, 2.0, lateral=(0.6, 0.0))
    left, right = render(scene, vp)
    m = algorithm(scene).measure(left, right, view_info(scene["sc"], scene["first"], vp))
    assert m.status in (MeasurementStatus.OUT_OF_VIEW, MeasurementStatus.DEGENERATE)
    assert np.all(np.isnan(m.T_r1_from_feature))


def test_bad_input_gives_no_pose(scene):
    alg = algorithm(scene)
    blank = np.full((512, 512), 20, np.uint8)
    noise = np.random.default_rng(3).integers(0, 255, (512, 512), dtype=np.uint8)
    for left, right in ((blank, blank), (noise, noise)):
        m = alg.measure(left, right)
        assert not m.ok
        assert np.all(np.isnan(m.T_r1_from_feature))


def test_tracks_a_moving_bus(scene):
    """One instance over frames moving 10 mm and 0.25° each: every frame ok and right."""
    alg = algorithm(scene)
    axis = np.array([0.3, 0.8, -0.5]) / np.linalg.norm([0.3, 0.8, -0.5])
    base = viewpoint(scene, 7.0, lateral=(0.1, 0.0))
    T_o2_from_r1 = base.T_o2_from_target @ np.linalg.inv(base.T_r1_from_feature)
    for k in range(4):
        T = base.T_r1_from_feature @ transform(
            Rotation.from_rotvec(np.radians(0.25) * k * axis).as_matrix(), [-0.01 * k, 0.0, 0.0]
        )
        vp = replace(base, T_r1_from_feature=T, T_o2_from_target=T_o2_from_r1 @ T)
        left, right = render(scene, vp, frame=k)
        m = alg.measure(left, right, view_info(scene["sc"], scene["first"], vp))
        assert m.ok, (k, m.detail)
        e = feature_error(m, vp.T_r1_from_feature)
        assert np.linalg.norm(e[:3]) < 0.05 and np.degrees(np.linalg.norm(e[3:])) < 1.0
    assert "track" in m.timings_ms and "detect" not in m.timings_ms


def test_box_symmetries():
    """A cube has 24 rotations onto itself, a box of three sizes 4."""
    assert len(BoxModel.of_size((1.0, 1.0, 1.0)).symmetries()) == 24
    assert len(BoxModel.of_size((1.0, 1.0, 2.0)).symmetries()) == 8
    assert len(BoxModel.of_size((1.0, 1.5, 2.0)).symmetries()) == 4


def test_mirror_pose_images_the_near_face_alike(scene):
    """The mirror of a turned pose puts the near face's corners on the same image rays, up to
    the perspective of the face's depth (the planar ambiguity the check guards against)."""
    from capturekit.vision.features.contour_model import project

    alg = algorithm(scene)
    R = Rotation.from_euler("zyx", (15.0, -10.0, 0.0), degrees=True).as_matrix()
    pose = BoxPose(R, np.array([12.0, 0.0, 0.0]))
    mirror = alg._mirror(pose)
    assert mirror is not None
    C = alg.cams[0].C
    face = np.array([[-0.5, y, z] for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    uv = project(C, face @ pose.R.T + pose.t)
    # The near face of the mirror is its −x face too (turned by less than 90°).
    uv_m = project(C, face @ mirror.R.T + mirror.t)
    assert np.max(np.abs(uv - uv_m)) < 2.0  # px, at 12 m: about the same outline
    angle = np.degrees(np.arccos((np.trace(R.T @ mirror.R) - 1) / 2))
    assert angle > 20.0  # a different attitude
