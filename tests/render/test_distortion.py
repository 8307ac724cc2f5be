"""Lens distortion in the renderer: a point lands where OpenCV's lens model puts it."""

import numpy as np
import pytest

from capturekit.core.camera.calibration import (
    T_camera_from_board,
    marker_points_board,
    refine_marker_centres,
    true_calibration,
)
from capturekit.core.camera.pinhole import PinholeCamera, distort_pixels, project
from capturekit.core.spatial.frames import transform
from capturekit.io.scenario_file import load_scenario

pytest.importorskip("moderngl")
cv2 = pytest.importorskip("cv2")

from capturekit.render.distortion import distortion_maps  # noqa: E402
from capturekit.render.renderer import Renderer, RenderItem  # noqa: E402

DIST = (-0.08, 0.02, 0.001, -0.0005, 0.0)


def _board_image(dist):
    sc = load_scenario(
        None, ["render.stars=0", f"cameras.distortion=[{', '.join(map(str, dist))}]"]
    )
    cal = sc.calibration
    truth = true_calibration(sc)
    T_cam = truth.T_r1_from_left
    # The board faces the left camera 0.75 m ahead, centred on its axis: the markers span
    # most of the image, out to where the distortion moves them by ~2–3 px.
    w = 2 * cal.margin + (cal.cols - 1) * cal.spacing
    centre = T_cam[:3, 3] + 0.75 * T_cam[:3, 2]
    R = T_cam[:3, :3]
    T_board = transform(R, centre - R @ np.array([w / 2, w / 2, 0.0]))
    r = Renderer(sc)
    try:
        r.add_calibration_board(cal.rows, cal.cols, cal.spacing, cal.diameter, cal.margin)
        img = r.render(T_cam, [RenderItem("board", T_board)]).astype(np.float64)
    finally:
        r.release()
    return sc, img, T_camera_from_board(T_cam, T_board), truth


def test_distortion_maps_invert_the_lens_model():
    K = PinholeCamera(512, 512, 36.0).K
    mx, my = distortion_maps(K, DIST, 512, 512)
    v, u = np.mgrid[0:512:37, 0:512:37]
    ideal = np.column_stack([mx[v, u].ravel(), my[v, u].ravel()]).astype(float)
    back = distort_pixels(K, DIST, ideal)
    assert np.abs(back - np.column_stack([u.ravel(), v.ravel()])).max() < 1e-3


def test_rendered_markers_land_where_project_points_predicts():
    sc, img, T_cb, truth = _board_image(DIST)
    cal = sc.calibration
    K = truth.K_left
    pts = marker_points_board(cal)
    rvec = cv2.Rodrigues(T_cb[:3, :3])[0]
    uv_cv = cv2.projectPoints(pts, rvec, T_cb[:3, 3], K, np.asarray(DIST))[0].reshape(-1, 2)
    # Our numpy model is OpenCV's.
    uv_ideal = project(K @ T_cb[:3, :], pts)
    assert np.abs(distort_pixels(K, DIST, uv_ideal) - uv_cv).max() < 1e-6
    shift = np.linalg.norm(uv_cv - uv_ideal, axis=1)
    assert shift.max() > 2.0  # the test means something
    found = refine_marker_centres(img, uv_cv, cal.rows, cal.cols, 0.5 * cal.diameter / cal.spacing)
    err = np.linalg.norm(found - uv_cv, axis=1)
    assert err.max() < 0.3, err.max()
    # ... and not where the pinhole puts them.
    assert np.linalg.norm(found - uv_ideal, axis=1).max() > 1.5


def test_zero_distortion_renders_the_pinhole_image():
    sc = load_scenario(None, ["render.stars=0"])
    assert not PinholeCamera.from_config(sc.cameras).distorted
    r = Renderer(sc)
    try:
        assert r._maps is None
    finally:
        r.release()
