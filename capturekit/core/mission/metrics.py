"""Pose-error metrics: per-axis errors, summary statistics, the SPEED score."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.spatial.frames import FloatArray, euler_zyx_deg

AXES = ("x", "y", "z", "psi1", "psi2", "psi3")


def pose_errors(T_meas: ArrayLike, T_true: ArrayLike) -> FloatArray:
    """(n, 6) errors, measured − true: position x, y, z (m) and the paper's Z-Y-X Euler
    angles ψ1, ψ2, ψ3 (deg, wrapped to ±180°), from stacks of 4×4 transforms."""
    Tm, Tt = np.asarray(T_meas, float), np.asarray(T_true, float)
    dp = Tm[:, :3, 3] - Tt[:, :3, 3]
    da = euler_zyx_deg(Rotation.from_matrix(Tm[:, :3, :3])) - euler_zyx_deg(
        Rotation.from_matrix(Tt[:, :3, :3])
    )
    da = (da + 180.0) % 360.0 - 180.0
    return np.hstack([dp, da])


def speed_score(T_meas: ArrayLike, T_true: ArrayLike) -> FloatArray:
    """Per-frame score of ESA's SPEED challenge, e_q + e_t: the rotation error angle (rad)
    plus the position error relative to the true distance."""
    Tm, Tt = np.asarray(T_meas, float), np.asarray(T_true, float)
    R = Rotation.from_matrix(Tm[:, :3, :3]).inv() * Rotation.from_matrix(Tt[:, :3, :3])
    e_t = np.linalg.norm(Tm[:, :3, 3] - Tt[:, :3, 3], axis=1) / np.linalg.norm(Tt[:, :3, 3], axis=1)
    return np.asarray(R.magnitude() + e_t)


@dataclass(frozen=True)
class ErrorSummary:
    """Mean (signed), RMS and 95th percentile of |e| per axis, over n samples."""

    n: int
    mean: FloatArray
    rms: FloatArray
    p95: FloatArray

    @classmethod
    def of(cls, errors: ArrayLike) -> ErrorSummary:
        e = np.atleast_2d(np.asarray(errors, float))
        if e.shape[0] == 0:
            nan = np.full(e.shape[1], np.nan)
            return cls(0, nan, nan, nan)
        return cls(
            e.shape[0],
            e.mean(axis=0),
            np.sqrt((e**2).mean(axis=0)),
            np.percentile(np.abs(e), 95, axis=0),
        )


def ape_translation_rmse(T_meas: ArrayLike, T_true: ArrayLike) -> float:
    """Absolute pose error, translation part, RMSE over frames, no alignment: evo's
    ``evo_ape`` default (``-r trans_part``) on the same two trajectories."""
    Tm, Tt = np.asarray(T_meas, float), np.asarray(T_true, float)
    return float(np.sqrt(np.mean(np.sum((Tm[:, :3, 3] - Tt[:, :3, 3]) ** 2, axis=1))))


def ape_rotation_rmse_deg(T_meas: ArrayLike, T_true: ArrayLike) -> float:
    """Absolute pose error, rotation angle, RMSE over frames in degrees (evo's
    ``-r angle_deg``)."""
    Tm, Tt = np.asarray(T_meas, float), np.asarray(T_true, float)
    R = Rotation.from_matrix(Tm[:, :3, :3]).inv() * Rotation.from_matrix(Tt[:, :3, :3])
    return float(np.degrees(np.sqrt(np.mean(R.magnitude() ** 2))))
