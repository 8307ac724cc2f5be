"""Pose-error metrics: per-axis errors, summary statistics, the SPEED score, and the
closed-loop mission's tracking, measurement-error and NEES figures (events.json)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.mission.events import (
    MeasurementError,
    MeasurementErrorStats,
    Nees,
    TrackingError,
)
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


# ---- the closed-loop mission's figures (events.json) -------------------------------------


def measurement_error_stats(
    position_error_xyz_m: ArrayLike, attitude_error_xyz_deg: ArrayLike
) -> MeasurementErrorStats:
    """``MeasurementErrorStats`` of (n, 3) position errors (m) and (n, 3) attitude errors
    (rotation vectors, deg); count 0 and None figures when n = 0."""
    dp = np.asarray(position_error_xyz_m, float).reshape(-1, 3)
    da = np.asarray(attitude_error_xyz_deg, float).reshape(-1, 3)
    if dp.shape[0] == 0:
        return MeasurementErrorStats(0, None, None, None, None, None, None)
    p, a = np.linalg.norm(dp, axis=1), np.linalg.norm(da, axis=1)

    def xyz(e: FloatArray) -> tuple[float, float, float]:
        r = np.sqrt(np.mean(e**2, axis=0))
        return (float(r[0]), float(r[1]), float(r[2]))

    return MeasurementErrorStats(
        count=int(dp.shape[0]),
        position_rms_m=float(np.sqrt(np.mean(p**2))),
        position_max_m=float(p.max()),
        attitude_rms_deg=float(np.sqrt(np.mean(a**2))),
        attitude_max_deg=float(a.max()),
        position_rms_xyz_m=xyz(dp),
        attitude_rms_xyz_deg=xyz(da),
    )


def measurement_error(
    T_meas: ArrayLike, T_true: ArrayLike, within_range_m: float
) -> MeasurementError:
    """The measurement error of the mission: measured poses (n, 4, 4) against the truth
    at their image times, position in the poses' parent frame (m), attitude the rotation
    vector of R_trueᵀ R_meas (deg); over all poses and over those whose true range is
    below ``within_range_m``."""
    Tm = np.asarray(T_meas, float).reshape(-1, 4, 4)
    Tt = np.asarray(T_true, float).reshape(-1, 4, 4)
    dp = Tm[:, :3, 3] - Tt[:, :3, 3]
    if Tm.shape[0]:
        R = Rotation.from_matrix(np.transpose(Tt[:, :3, :3], (0, 2, 1)) @ Tm[:, :3, :3])
        da = np.degrees(R.as_rotvec().reshape(-1, 3))
    else:
        da = np.zeros((0, 3))
    near = np.linalg.norm(Tt[:, :3, 3], axis=1) < within_range_m
    everything = measurement_error_stats(dp, da)
    return MeasurementError(
        **{f.name: getattr(everything, f.name) for f in fields(MeasurementErrorStats)},
        within_2m=measurement_error_stats(dp[near], da[near]),
    )


def tracking_error(err: FloatArray, mask: np.ndarray) -> TrackingError:
    """``TrackingError`` of the masked rows of (n, 6) pose errors (m, rotation vector rad)."""
    e = np.asarray(err, float)[mask]
    if e.shape[0] == 0:
        return TrackingError(0, None, None, None, None)
    pos = np.linalg.norm(e[:, :3], axis=1)
    att = np.degrees(np.linalg.norm(e[:, 3:], axis=1))
    return TrackingError(
        samples=int(e.shape[0]),
        position_max_m=float(pos.max()),
        attitude_max_deg=float(att.max()),
        position_rms_m=float(np.sqrt(np.mean(pos**2))),
        attitude_rms_deg=float(np.sqrt(np.mean(att**2))),
    )


def nees_summary(nees: FloatArray, mask: np.ndarray, dof: int) -> Nees:
    """Mean NEES over the masked rows, the two-sided 95 % bounds of its χ²(dof·n)/n, and
    the fraction of samples within the per-sample 95 % bound."""
    from scipy.special import gammaincinv

    def chi2_ppf(p: float, k: int) -> float:
        # scipy.stats.chi2.ppf's own formula, without importing scipy.stats (~1 s).
        return float(2.0 * gammaincinv(k / 2, p))

    x = np.asarray(nees, float)[mask & np.isfinite(nees)]
    n = int(x.size)
    if n == 0:
        return Nees(None, None, None, dof, 0, None)
    mean = float(x.mean())
    return Nees(
        mean=mean if math.isfinite(mean) else None,
        lower=chi2_ppf(0.025, dof * n) / n,
        upper=chi2_ppf(0.975, dof * n) / n,
        dof=dof,
        samples=n,
        fraction_within_95=float(np.mean(x <= chi2_ppf(0.95, dof))),
    )
