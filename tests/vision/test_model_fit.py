"""The model fit (``vision.model_fit``), its edge model (``vision.walls``) and the edge
estimator (``vision.refine``) on synthetic data: no rendering."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.spatial.frames import invert_transform, transform
from capturekit.core.spatial.geometry import target_corner_points, target_support_frames
from capturekit.io.scenario_file import load_scenario
from capturekit.vision.model_fit import (
    SupportModel,
    _apply,
    _residuals,
    fit_pose,
    line_errors,
    model_lines,
    reprojected,
)
from capturekit.vision.refine import LineSamples, peak_offsets
from capturekit.vision.walls import SEPARATED_PX, edge_shift_px


@pytest.fixture(scope="module")
def model():
    sc = load_scenario()
    T_r2_from_target = invert_transform(target_support_frames(sc.target).T_points_from_r2)
    P = target_corner_points(sc.target)
    corners_r2 = P @ T_r2_from_target[:3, :3].T + T_r2_from_target[:3, 3]
    return SupportModel.of(corners_r2, sc.target.support.bar_thickness, true_calibration(sc))


def _pose(range_m, turn_deg, lateral=(0.0, 0.0)):
    """Σ_R2 at ``range_m`` in front of Σ_R1 (its normal towards +x, away from the
    cameras), turned by ``turn_deg`` (Z-Y-X)."""
    R0 = np.eye(3)
    R = R0 @ Rotation.from_euler("ZYX", turn_deg, degrees=True).as_matrix()
    return transform(R, [range_m, *lateral])


def _samples_on(lines, scatter_px=0.1, points=16):
    """The measurements a perfect image would give: each line's points on the model's line,
    spread uniformly over the middle 76 % of it."""
    uv = lines.ends_uv
    centre = uv.mean(axis=2)
    length = np.linalg.norm(uv[..., 1, :] - uv[..., 0, :], axis=-1)
    shape = lines.offsets.shape
    full = np.full(shape, points)
    return LineSamples(
        lines.normals,
        lines.offsets,
        full,
        full,
        full,
        centre,
        0.76 * length / np.sqrt(12.0),
        np.full(shape, scatter_px),
    )


def test_the_jacobian_is_the_finite_differences():
    rng = np.random.default_rng(1)
    C = np.zeros((2, 3, 4))
    C[:, :3, :3] = [[800.0, 0.0, 256.0], [0.0, 800.0, 256.0], [0.0, 0.0, 1.0]]
    C[1, 0, 3] = -0.36 * 800.0
    ends = rng.normal(0.0, 0.3, (2, 6, 2, 3))
    T = transform(Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix(), [0.1, 0.2, 5.0])
    E = rng.uniform(200.0, 300.0, (2, 6, 2, 2))
    _, J = _residuals(C, ends, T, E)
    numeric = np.zeros_like(J)
    for i in range(6):
        step = np.zeros(6)
        step[i] = 1e-6
        plus, _ = _residuals(C, ends, _apply(T, step), E)
        minus, _ = _residuals(C, ends, _apply(T, -step), E)
        numeric[..., i] = (plus - minus) / 2e-6
    np.testing.assert_allclose(J, numeric, atol=1e-6 * np.abs(J).max())


def test_apply_is_the_rotation_vector_on_the_right():
    T = transform(Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix(), [1.0, 2.0, 3.0])
    step = np.array([0.01, -0.02, 0.03, 0.2, -0.1, 0.05])
    out = _apply(T, step)
    np.testing.assert_allclose(out[:3, 3], T[:3, 3] + step[:3])
    expected = T[:3, :3] @ Rotation.from_rotvec(step[3:]).as_matrix()
    np.testing.assert_allclose(out[:3, :3], expected, atol=1e-15)


@pytest.mark.parametrize(
    ("range_m", "turn_deg", "lateral"),
    [(2.0, (5.0, -10.0, 8.0), (0.1, 0.05)), (4.6, (-15.0, 12.0, 3.0), (0.7, 0.7)),
     (7.5, (10.0, 18.0, -12.0), (-0.8, 1.2))],
)  # fmt: skip
def test_a_pose_is_recovered_from_its_own_lines(model, range_m, turn_deg, lateral):
    """From a start 2 cm and 1.5° off, the fit returns the pose the lines were made at."""
    T_true = _pose(range_m, turn_deg, lateral)
    lines = model_lines(model, T_true, None)
    samples = _samples_on(lines)
    T_start = _apply(T_true, np.array([0.02, -0.01, 0.01, 0.02, -0.015, 0.01]))
    fit = fit_pose(model, model_lines(model, T_start, None), samples, T_start, iterations=4)
    assert fit is not None and fit.dof == 2 * 12 - 6
    np.testing.assert_allclose(fit.T_r1_from_r2, T_true, atol=1e-7)
    assert np.nanmax(fit.residual_px) < 1e-5
    # The covariance shrinks with the lines' scatter (the model's own error aside).
    tighter = fit_pose(model, lines, _samples_on(lines, 0.02), T_true)
    assert tighter is not None
    assert np.all(np.diag(tighter.covariance) < np.diag(fit.covariance))


def test_a_line_alone_off_the_model_shows_in_its_residual(model):
    """One line moved by half a pixel: the rigid fit leaves most of it on that line."""
    T_true = _pose(4.6, (5.0, -6.0, 4.0), (0.2, 0.3))
    lines = model_lines(model, T_true, None)
    samples = _samples_on(lines)
    moved = samples.offsets.copy()
    moved[1, 3] += 0.5  # the right image's upper inner line
    centre = samples.centre.copy()
    centre[1, 3] += 0.5 * samples.normals[1, 3]
    off = LineSamples(
        samples.normals, moved, samples.count, samples.used, samples.inside, centre,
        samples.along_std, samples.across_std,
    )  # fmt: skip
    fit = fit_pose(model, lines, off, T_true, iterations=3)
    assert fit is not None
    worst = np.unravel_index(np.nanargmax(fit.residual_px), fit.residual_px.shape)
    assert worst == (1, 3) and fit.residual_px[1, 3] > 0.3


def test_reprojected_lines_are_the_model_lines_elsewhere(model):
    T0 = _pose(3.0, (4.0, -3.0, 2.0))
    T1 = _apply(T0, np.array([0.01, 0.02, -0.03, 0.01, 0.005, -0.01]))
    again = reprojected(model, model_lines(model, T0, None), T1)
    direct = model_lines(model, T1, None)
    np.testing.assert_allclose(again.ends_uv, direct.ends_uv, atol=1e-9)
    np.testing.assert_allclose(again.corners_uv, direct.corners_uv, atol=1e-9)


def test_lines_along_the_pixel_grid_get_the_locking_error(model):
    lines = model_lines(model, _pose(4.0, (0.0, 0.0, 0.0)), None)
    errors = line_errors(lines, 0.04, 0.07)
    # Target and chaser aligned: the right bar runs along the image columns.
    np.testing.assert_allclose(errors[:, :2], np.hypot(0.04, 0.07), atol=1e-3)
    np.testing.assert_allclose(errors[:, 2:], 0.04)  # the slanted bars


def test_a_wall_shifts_the_edge_by_its_brightness_or_jumps_to_the_larger_step():
    # Narrow: the brightness-weighted mean of the two steps, h1 / (h1 + h2) of the width.
    theta = np.radians([10.0, 45.0, 70.0])
    rho = np.cos(theta) / (np.cos(theta) + np.sin(theta))
    w = np.full(3, 0.3)
    np.testing.assert_allclose(edge_shift_px(w, theta), rho * w, atol=0.02)
    # Hidden (one step) or no width: the front edge.
    assert np.allclose(edge_shift_px(np.array([0.8, 0.0]), np.radians([90.0, 30.0])), 0.0)
    # Wide: the larger step's edge, the back one for a bright wall, the front for a faint.
    wide = np.full(2, SEPARATED_PX)
    shift = edge_shift_px(wide, np.radians([10.0, 75.0]))
    assert abs(shift[0] - SEPARATED_PX) < 0.1 and abs(shift[1]) < 0.1


def _step_profiles(phases):
    """Refine's profiles (bilinear samples at 0.5 px steps) of a sharp step between two
    pixels' worth of area, the step at each sub-pixel phase."""
    pix = np.arange(-16, 17, dtype=float)
    offsets = np.arange(-4.0, 4.0001, 0.5)
    rows = []
    for ph in phases:
        edge = ph - 0.5
        p = np.clip(pix + 0.5 - edge, 0.0, 1.0)  # box-integrated pixels
        s = edge + offsets
        fl = np.floor(s).astype(int)
        fr = s - fl
        rows.append(p[fl + 16] * (1 - fr) + p[fl + 17] * fr)
    return np.array(rows)


def test_the_centroid_estimator_does_not_lock_to_the_pixels():
    phases = np.linspace(0.0, 1.0, 20, endpoint=False)
    profiles = _step_profiles(phases)  # sampled about the true edge: 0 is the truth
    parabola, ok_p = peak_offsets(profiles, smooth=True)
    centroid, ok_c = peak_offsets(profiles, smooth=True, centroid=True)
    assert ok_p.all() and ok_c.all()
    assert np.abs(parabola).max() > 0.1  # the parabola's pixel locking
    assert np.abs(centroid).max() < 0.01
