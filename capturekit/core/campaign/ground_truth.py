"""Figures of a ground-truth mission's trajectory: when it is first within the thresholds."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def rotation_angle_deg(quat_wxyz: np.ndarray, reference_wxyz: np.ndarray) -> np.ndarray:
    """Angle (deg) of the rotation between unit quaternions (n, 4) and one reference."""
    q = np.asarray(quat_wxyz, float)
    r = np.asarray(reference_wxyz, float)
    dot = np.clip(np.abs(q @ r), 0.0, 1.0)
    return np.degrees(2.0 * np.arccos(dot))


def first_within(
    time_s: np.ndarray,
    position_xyz: np.ndarray,
    quat_wxyz: np.ndarray,
    desired_position: ArrayLike,
    desired_quat_wxyz: ArrayLike,
    position_threshold: float,
    attitude_threshold_deg: float,
) -> tuple[float | None, float, float]:
    """First time the pose is within both thresholds of the desired one (None if never),
    and the smallest position and attitude errors over the run."""
    dp = np.linalg.norm(np.asarray(position_xyz, float) - np.asarray(desired_position), axis=1)
    da = rotation_angle_deg(quat_wxyz, np.asarray(desired_quat_wxyz, float))
    inside = np.flatnonzero((dp <= position_threshold) & (da <= attitude_threshold_deg))
    t = float(np.asarray(time_s)[inside[0]]) if inside.size else None
    return t, float(dp.min()), float(da.min())
