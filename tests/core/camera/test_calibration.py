"""Board geometry, poses, marker refinement and triangulation of core.calibration."""

import numpy as np
import pytest

from capturekit.core.camera.calibration import (
    StereoCalibration,
    T_camera_from_board,
    board_poses,
    canonical_grid_order,
    circle_centre_shift_px,
    marker_points_board,
    refine_marker_centres,
    true_calibration,
)
from capturekit.core.camera.pinhole import PinholeCamera, project
from capturekit.core.spatial.frames import rotation_angle_deg, transform_from_pose


def test_marker_points_row_by_row(paper):
    cal = paper.calibration
    pts = marker_points_board(cal)
    assert pts.shape == (cal.rows * cal.cols, 3)
    np.testing.assert_allclose(pts[0], [cal.margin, cal.margin, 0.0])
    np.testing.assert_allclose(pts[1], [cal.margin + cal.spacing, cal.margin, 0.0])
    np.testing.assert_allclose(pts[cal.cols], [cal.margin, cal.margin + cal.spacing, 0.0])


def test_true_calibration_is_normalized_and_matches_the_mounts(paper):
    truth = true_calibration(paper)
    for C in (truth.C_left, truth.C_right):
        assert C.shape == (3, 4) and C[0, 0] == pytest.approx(1.0)
    assert truth.baseline_m == pytest.approx(0.36)
    # A point straight ahead of the left camera lands on its principal point.
    uv = project(truth.C_left, [[3.0, -0.18, 0.0]])[0]
    np.testing.assert_allclose(uv, [255.5, 255.5], atol=1e-9)


@pytest.mark.parametrize("k", range(8))
def test_canonical_grid_order_undoes_index_symmetries(k):
    rows = cols = 5
    r, c = np.mgrid[0:rows, 0:cols]
    # A slightly rotated, sheared grid: columns step right, rows step down.
    g = np.stack([100 + 20 * c + 3 * r, 50 + 18 * r - 2 * c], axis=-1).astype(float)
    scrambled = np.rot90(g, k % 4)
    if k >= 4:
        scrambled = scrambled.transpose(1, 0, 2)
    out = canonical_grid_order(scrambled.reshape(-1, 2), rows, cols)
    np.testing.assert_array_equal(out, g.reshape(-1, 2))


def _tilted_view(paper, tilt_deg=40.0):
    truth = true_calibration(paper)
    T_r1_from_board = transform_from_pose([1.5, -0.25, -0.2], [90.0 + tilt_deg, 0.0, 90.0 - 25.0])
    return truth, T_camera_from_board(truth.T_r1_from_left, T_r1_from_board)


def test_circle_centre_shift_matches_the_image_ellipse(paper):
    truth, T_cb = _tilted_view(paper)
    K, radius = truth.K_left, 0.05
    centre = np.array([[0.1, 0.2, 0.0]])
    shift = circle_centre_shift_px(K, T_cb, centre, radius)[0]
    # Independent check: the centre of the image of points on the circle.
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    ring = centre + radius * np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])
    C = K @ T_cb[:3, :]
    uv = project(C, ring)
    # A least-squares conic through the image points, and its centre.
    m = uv.mean(axis=0)
    u, v = ((uv - m) / 10.0).T
    D = np.column_stack([u * u, u * v, v * v, u, v, np.ones_like(u)])
    A, B, Cc, Dd, E, _ = np.linalg.svd(D)[2][-1]
    ellipse_centre = m + 10.0 * np.linalg.solve([[2 * A, B], [B, 2 * Cc]], [-Dd, -E])
    expected = project(C, centre)[0] - ellipse_centre
    assert np.linalg.norm(shift) > 0.05  # a tilted, large circle: a real effect
    np.testing.assert_allclose(shift, expected, atol=1e-6)
    # Fronto-parallel: the image is a similar circle, centred on the image of the centre.
    T_front = np.eye(4)
    T_front[2, 3] = 1.0
    np.testing.assert_allclose(circle_centre_shift_px(K, T_front, centre, radius), 0, atol=1e-9)


def _disc_image(K, T_cb, centres, radius, box, size=512, ss=8):
    """Grey image of dark discs on white, box-filtered from ss×ss samples per pixel;
    only the pixels in box = (u0, v0, u1, v1) are drawn (the rest is white)."""
    u0, v0, u1, v1 = box
    Hi = np.linalg.inv((K @ T_cb[:3, :])[:, [0, 1, 3]])
    su = u0 + (np.arange((u1 - u0) * ss) + 0.5) / ss - 0.5
    sv = v0 + (np.arange((v1 - v0) * ss) + 0.5) / ss - 0.5
    uu, vv = np.meshgrid(su, sv)
    p = Hi @ np.vstack([uu.ravel(), vv.ravel(), np.ones(uu.size)])
    x, y = p[0] / p[2], p[1] / p[2]
    dark = np.zeros(uu.size, bool)
    for cx, cy, _ in centres:
        dark |= (x - cx) ** 2 + (y - cy) ** 2 < radius**2
    crop = np.where(dark, 10.0, 200.0).reshape(v1 - v0, ss, u1 - u0, ss).mean(axis=(1, 3))
    img = np.full((size, size), 200.0)
    img[v0:v1, u0:u1] = crop
    return img


def test_refine_marker_centres_is_sub_pixel_exact(paper):
    cal = paper.calibration
    truth, T_cb = _tilted_view(paper, tilt_deg=30.0)
    pts = marker_points_board(cal)
    radius = 0.5 * cal.diameter
    C = truth.K_left @ T_cb[:3, :]
    ellipse_centres = project(C, pts) - circle_centre_shift_px(truth.K_left, T_cb, pts, radius)
    lo, hi = ellipse_centres.min(axis=0) - 20, ellipse_centres.max(axis=0) + 20
    img = _disc_image(truth.K_left, T_cb, pts, radius, (*lo.astype(int), *hi.astype(int)))
    rng = np.random.default_rng(1)
    coarse = ellipse_centres + rng.uniform(-0.7, 0.7, ellipse_centres.shape)
    fine = refine_marker_centres(img, coarse, cal.rows, cal.cols, radius / cal.spacing)
    err = np.linalg.norm(fine - ellipse_centres, axis=1)
    # The 8×8-sample test image itself is exact to ~0.01 px (its dark-area centroids).
    assert err.max() < 0.03, err.max()
    # A blank image has no edges: every centre is NaN.
    blank = refine_marker_centres(np.full_like(img, 200.0), coarse, cal.rows, cal.cols, 0.25)
    assert np.isnan(blank).all()


def test_board_poses_are_seen_whole_by_both_cameras(paper):
    cal = paper.calibration
    poses = board_poses(paper, np.random.default_rng(3))
    again = board_poses(paper, np.random.default_rng(3))
    assert len(poses) == cal.views
    np.testing.assert_array_equal(np.asarray(poses), np.asarray(again))
    truth = true_calibration(paper)
    cam = PinholeCamera.from_config(paper.cameras)
    pts = marker_points_board(cal)
    R_facing = truth.T_r1_from_left[:3, :3]
    centre = np.array([cal.margin + 3 * cal.spacing, cal.margin + 3 * cal.spacing, 0.0])
    for T in poses:
        P = pts @ T[:3, :3].T + T[:3, 3]
        for C in (truth.C_left, truth.C_right):
            uv = project(C, P)
            assert uv.min() > 0 and uv.max() < cam.width_px - 1
        assert cal.min_distance <= (T[:3, :3] @ centre + T[:3, 3])[0] <= cal.max_distance
        assert rotation_angle_deg(R_facing, T[:3, :3]) <= cal.max_tilt_deg + 1e-9


def test_impossible_poses_are_a_clear_error(paper):
    from dataclasses import replace

    far_too_close = replace(
        paper, calibration=replace(paper.calibration, min_distance=0.3, max_distance=0.4)
    )
    with pytest.raises(ValueError, match="not wholly seen by both cameras"):
        board_poses(far_too_close, np.random.default_rng(0), max_tries=2000)


def test_from_parts_builds_normalized_matrices(paper):
    truth = true_calibration(paper)
    K = truth.K_left * np.array([[1.01, 1, 1], [1, 1.01, 1], [1, 1, 1]])
    calib = StereoCalibration.from_parts(K, K, truth.T_r1_from_left, truth.T_r1_from_right)
    assert calib.C_left[0, 0] == 1.0 and calib.C_right[0, 0] == 1.0
    assert not np.allclose(calib.C_left, truth.C_left)
