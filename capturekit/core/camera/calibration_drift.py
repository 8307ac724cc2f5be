"""The pose error a drift of the calibrated stereo pair causes, as a covariance.

After their calibration the base cameras may drift (thermally, mechanically): the focal
length, the baseline, the right camera's attitude relative to the left. Every measurement of
the support's pose then carries the same error, which the navigation filter cannot average
out over many measurements: its estimate carries that error in full, while its own
covariance shrinks with each pose fused. ``CalibrationDrift`` gives the error's covariance at
a pose, to first order, from the chaser's calibration and a specification of the drift
(``navigation.calibration_drift``, 1σ per parameter): the support's corners P1–P6 at the pose
are imaged by the pair drifted by a small step of one parameter, triangulated with the
calibration (Eqs. 9–11) and turned into Σ_R2 (Eqs. 18–31); the pose's error per step is a
column of the Jacobian J, and the covariance J diag(σ²) Jᵀ (position in Σ_R1, the rotation
vector in Σ_R2's axes: the navigation's residual).

A focal-length drift scales the depth along the boresight; a baseline drift scales the
position about the pair; a turn of the right camera about its vertical axis shifts every
disparity, a depth error that grows as R² (0.1 mrad is ~6 mm at 4.6 m for the paper's pair).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.camera.pinhole import project, projection_matrix
from capturekit.core.camera.stereo import triangulate
from capturekit.core.config.mission import CalibrationDriftConfig
from capturekit.core.config.scenario import Scenario
from capturekit.core.spatial.frames import FloatArray, rotation_angle_deg
from capturekit.core.spatial.geometry import support_corners_r2
from capturekit.core.target.support import frames_from_corner_points

STEP = 1e-6  # of each parameter (relative, or rad): far inside its linear range
# The pose moves this much (of its range, or turns so far) before the covariance is worked
# out again: it changes slowly with the view, and a Jacobian costs ~1 ms.
REFRESH_RANGE, REFRESH_DEG = 0.02, 2.0


def _camera_matrices(
    cal: StereoCalibration, focal: float, baseline: float, right_turn: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """C of the left and right cameras drifted by the relative ``focal`` and ``baseline``
    changes and the right camera's rotation vector ``right_turn`` (its optical axes)."""
    K_l, K_r = cal.K_left.copy(), cal.K_right.copy()
    for K in (K_l, K_r):
        K[:2, :2] *= 1.0 + focal
    T_l, T_r = cal.T_r1_from_left.copy(), cal.T_r1_from_right.copy()
    mid = 0.5 * (T_l[:3, 3] + T_r[:3, 3])
    for T in (T_l, T_r):
        T[:3, 3] = mid + (1.0 + baseline) * (T[:3, 3] - mid)
    T_r[:3, :3] = T_r[:3, :3] @ Rotation.from_rotvec(right_turn).as_matrix()
    return projection_matrix(K_l, T_l), projection_matrix(K_r, T_r)


class CalibrationDrift:
    """The pose error's covariance from a drift of the base pair (module doc)."""

    @classmethod
    def of(cls, scenario: Scenario, calibration: StereoCalibration) -> CalibrationDrift | None:
        """The scenario's ``navigation.calibration_drift`` about the chaser's calibration;
        None where it specifies no drift."""
        drift = cls(
            calibration, support_corners_r2(scenario.target), scenario.navigation.calibration_drift
        )
        return drift if drift.on else None

    def __init__(
        self,
        calibration: StereoCalibration,
        corners_r2: ArrayLike,
        config: CalibrationDriftConfig,
    ):
        self.calibration = calibration
        self.corners_r2 = np.asarray(corners_r2, dtype=float).reshape(6, 3)
        self.sigmas = np.array(
            [
                config.focal_scale_std,
                config.baseline_scale_std,
                *np.radians(np.asarray(config.right_attitude_std_deg, dtype=float)),
            ]
        )
        self._steps = []  # the drifted pairs, one per parameter with a σ
        for j in np.flatnonzero(self.sigmas > 0.0):
            d = np.zeros(5)
            d[j] = STEP
            self._steps.append((int(j), _camera_matrices(calibration, d[0], d[1], d[2:])))
        self._at: FloatArray | None = None
        self._cov = np.zeros((6, 6))

    @property
    def on(self) -> bool:
        return bool(self._steps)

    def jacobian(self, T_r1_from_r2: ArrayLike) -> FloatArray:
        """(6, 5) the pose error per unit of each parameter (focal scale, baseline scale,
        the right camera's rotation about its x, y, z), zero for a parameter without σ."""
        T = np.asarray(T_r1_from_r2, dtype=float)
        X = self.corners_r2 @ T[:3, :3].T + T[:3, 3]
        cal = self.calibration
        T_ref = self._measured(cal.C_left, cal.C_right, X)  # the calibration's own pose
        J = np.zeros((6, 5))
        for j, (C_l, C_r) in self._steps:
            T_j = self._measured(C_l, C_r, X)
            J[:3, j] = (T_j[:3, 3] - T_ref[:3, 3]) / STEP
            J[3:, j] = Rotation.from_matrix(T_ref[:3, :3].T @ T_j[:3, :3]).as_rotvec() / STEP
        return J

    def _measured(self, C_left: FloatArray, C_right: FloatArray, X_r1: FloatArray) -> FloatArray:
        """Σ_R2 from the corners as the drifted pair images them and the calibration
        triangulates them."""
        cal = self.calibration
        P = triangulate(cal.C_left, cal.C_right, project(C_left, X_r1), project(C_right, X_r1))
        return frames_from_corner_points(P).T_points_from_r2

    def covariance(self, T_r1_from_r2: ArrayLike) -> FloatArray:
        """6×6 J diag(σ²) Jᵀ at the pose (zeros with no drift); worked out again once the
        pose has moved by ``REFRESH_RANGE`` of its range or turned by ``REFRESH_DEG`` since
        the last time."""
        if not self.on:
            return np.zeros((6, 6))
        T = np.asarray(T_r1_from_r2, dtype=float)
        if not np.all(np.isfinite(T)):
            return np.full((6, 6), np.nan)
        if self._at is None or not _near(self._at, T):
            J = self.jacobian(T)
            self._cov = (J * self.sigmas**2) @ J.T
            self._at = T.copy()
        return self._cov.copy()


def _near(T_a: FloatArray, T_b: FloatArray) -> bool:
    moved = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    if moved > REFRESH_RANGE * float(np.linalg.norm(T_a[:3, 3])):
        return False
    return bool(rotation_angle_deg(T_a[:3, :3], T_b[:3, :3]) <= REFRESH_DEG)
