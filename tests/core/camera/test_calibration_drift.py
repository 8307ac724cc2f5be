"""The pose error a drift of the base pair causes (``core.camera.calibration_drift``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.calibration_drift import CalibrationDrift, _camera_matrices
from capturekit.core.camera.pinhole import project
from capturekit.core.camera.stereo import triangulate
from capturekit.core.config.mission import CalibrationDriftConfig
from capturekit.core.spatial.frames import transform
from capturekit.core.spatial.geometry import support_corners_r2
from capturekit.core.target.support import frames_from_corner_points

DRIFT = CalibrationDriftConfig(
    focal_scale_std=5e-4, baseline_scale_std=5e-4, right_attitude_std_deg=(0.005, 0.005, 0.005)
)


@pytest.fixture()
def drift(paper):
    return CalibrationDrift(true_calibration(paper), support_corners_r2(paper.target), DRIFT)


def _pose(rng, range_m):
    """Σ_R2 ahead of the pair (Σ_R1's x is the boresight), turned by up to 20° per axis."""
    R = Rotation.from_euler("ZYX", rng.uniform(-20, 20, 3), degrees=True).as_matrix()
    base = Rotation.from_euler("ZYX", [180.0, 0.0, 0.0], degrees=True).as_matrix()
    lateral = rng.uniform(-0.1, 0.1, 2) * range_m
    return transform(base @ R, [range_m, *lateral])


def _measured(cal, corners_r2, T, focal=0.0, baseline=0.0, turn=(0.0, 0.0, 0.0)):
    """Σ_R2 measured through the drifted pair (finite drift), in full."""
    X = corners_r2 @ T[:3, :3].T + T[:3, 3]
    C_l, C_r = _camera_matrices(cal, focal, baseline, np.asarray(turn, float))
    P = triangulate(cal.C_left, cal.C_right, project(C_l, X), project(C_r, X))
    return frames_from_corner_points(P).T_points_from_r2


def test_the_jacobian_predicts_a_finite_drift(paper, drift):
    cal, corners = true_calibration(paper), support_corners_r2(paper.target)
    rng = np.random.default_rng(3)
    for _ in range(10):
        T = _pose(rng, rng.uniform(2.0, 8.0))
        d = rng.normal(size=5) * np.array([5e-4, 5e-4, 1e-4, 1e-4, 1e-4])
        T_ref = _measured(cal, corners, T)
        T_d = _measured(cal, corners, T, d[0], d[1], d[2:])
        e = np.concatenate(
            [
                T_d[:3, 3] - T_ref[:3, 3],
                Rotation.from_matrix(T_ref[:3, :3].T @ T_d[:3, :3]).as_rotvec(),
            ]
        )
        predicted = drift.jacobian(T) @ d
        # First order: within a few per cent of the drift's whole effect (its terms mix).
        for part in (slice(0, 3), slice(3, 6)):
            assert np.linalg.norm(predicted[part] - e[part]) <= 0.05 * np.linalg.norm(e[part])


def test_a_turn_of_the_right_camera_is_a_depth_error_growing_as_the_range_squared(paper, drift):
    cal = true_calibration(paper)
    rng = np.random.default_rng(7)
    for range_m in (2.0, 4.6, 8.0):
        T = _pose(rng, range_m)
        J = drift.jacobian(T)
        # About the right camera's vertical axis (its optical y): every disparity shifts by
        # f·δ, the depth by R²·δ / baseline, along the boresight (Σ_R1's x).
        depth_per_rad = abs(J[0, 3])
        expected = T[0, 3] ** 2 / cal.baseline_m
        assert depth_per_rad == pytest.approx(expected, rel=0.1)
        # A focal drift scales the depth, not the lateral position.
        assert J[0, 0] == pytest.approx(-T[0, 3], rel=0.05)


def test_the_covariance_is_the_jacobians_and_follows_the_pose(paper, drift):
    rng = np.random.default_rng(11)
    T = _pose(rng, 4.6)
    B = drift.covariance(T)
    sig = np.array([5e-4, 5e-4, *np.radians([0.005] * 3)])
    J = drift.jacobian(T)
    assert np.allclose(B, (J * sig**2) @ J.T)
    assert np.allclose(B, B.T) and np.linalg.eigvalsh(B).min() > -1e-18
    # At the paper's range the turn about the vertical dominates: ~5–7 mm in depth.
    assert 4e-3 < np.sqrt(B[0, 0]) < 8e-3
    # A small move keeps it; a move beyond 2 % of the range works it out again.
    T_near = T.copy()
    T_near[1, 3] += 0.01
    assert np.array_equal(drift.covariance(T_near), B)
    T_far = T.copy()
    T_far[0, 3] *= 1.5
    assert drift.covariance(T_far)[0, 0] > 2.0 * B[0, 0]
    assert np.isnan(drift.covariance(np.full((4, 4), np.nan))).all()


def test_no_drift_is_no_term(paper):
    cal = true_calibration(paper)
    assert CalibrationDrift.of(paper, cal) is None  # the paper's scenario: none specified
    none = CalibrationDrift(cal, support_corners_r2(paper.target), CalibrationDriftConfig())
    assert not none.on and not none.covariance(np.eye(4)).any()
    one = CalibrationDrift(
        cal, support_corners_r2(paper.target), CalibrationDriftConfig(baseline_scale_std=1e-3)
    )
    J = one.jacobian(_pose(np.random.default_rng(1), 5.0))
    assert not J[:, [0, 2, 3, 4]].any() and J[:, 1].any()
