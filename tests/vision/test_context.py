"""The algorithms' context and per-frame knowledge, from a scene state."""

from dataclasses import replace

import numpy as np

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.pinhole import PinholeCamera, project, projection_matrix
from capturekit.core.mission.scene import initial_state, scene_state
from capturekit.core.spatial.frames import quat_wxyz_from_rotation
from capturekit.core.spatial.geometry import support_centre_triangle
from capturekit.io.scenario_file import load_scenario
from capturekit.vision.context import frame_info, reference_points, vision_context


def test_sun_direction_is_the_sun_in_the_base_axes():
    from scipy.spatial.transform import Rotation

    sc = load_scenario()
    R = Rotation.from_euler("z", 90, degrees=True)
    state = scene_state(
        sc, np.zeros(3), quat_wxyz_from_rotation(R), np.zeros(6), np.ones(3), [1.0, 0, 0, 0]
    )
    s = np.asarray(sc.render.sun_direction, float)
    expected = R.as_matrix().T @ (s / np.linalg.norm(s))
    np.testing.assert_allclose(frame_info(sc, state).sun_direction_r1, expected, atol=1e-15)


def test_derived_reference_points_are_the_projected_triangle_centroid():
    sc = load_scenario()
    state = initial_state(sc)
    pr1_l, pr2_l, pr1_r, pr2_r = reference_points(sc, state)
    T = state.bodies["target"]
    centroid = support_centre_triangle(sc.target).mean(axis=0) @ T[:3, :3].T + T[:3, 3]
    K = PinholeCamera.from_config(sc.cameras).K
    for uv, cam in ((pr1_l, "base_left"), (pr1_r, "base_right")):
        want = project(projection_matrix(K, state.cameras[cam]), centroid[None])[0]
        np.testing.assert_allclose(uv, want, atol=1e-9)
    for uv in (pr1_l, pr2_l, pr1_r, pr2_r):
        assert 0 < uv[0] < sc.cameras.width_px and 0 < uv[1] < sc.cameras.height_px
    assert np.linalg.norm(pr2_l - pr1_l) > 5.0  # Pr2 on the panel, away from Pr1


def test_given_reference_points_win_over_the_derived_ones():
    sc = load_scenario()
    vision = replace(sc.vision, pr1_left=(10.0, 20.0), pr2_right=(30.0, 40.0))
    sc2 = replace(sc, vision=vision)
    state = initial_state(sc2)
    derived = reference_points(sc, state)
    got = reference_points(sc2, state)
    np.testing.assert_array_equal(got[0], [10.0, 20.0])
    np.testing.assert_array_equal(got[3], [30.0, 40.0])
    np.testing.assert_array_equal(got[1], derived[1])
    np.testing.assert_array_equal(got[2], derived[2])


def test_context_carries_the_calibration_and_the_first_frames_lighting():
    sc = load_scenario()
    state = initial_state(sc)
    calib = true_calibration(sc)
    ctx = vision_context(sc, calib, state)
    assert ctx.calibration is calib
    assert (ctx.width_px, ctx.height_px) == (sc.cameras.width_px, sc.cameras.height_px)
    assert ctx.illumination is not None
    np.testing.assert_array_equal(
        ctx.illumination.sun_direction_r1, frame_info(sc, state).sun_direction_r1
    )
