"""Typed records of the vision measurement: one per stereo frame."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from capturekit.core.spatial.frames import FloatArray


class MeasurementStatus(enum.Enum):
    """Outcome of one stereo frame; only ``ok`` carries a pose."""

    OK = "ok"
    NOT_RECOGNISED = "not_recognised"  # the support's six lines were not found
    OUT_OF_VIEW = "out_of_view"  # the support is (partly) outside an image
    DEGENERATE = "degenerate"  # lines found, but the reconstructed geometry is inconsistent


@dataclass(frozen=True)
class PoseNoise:
    """An algorithm's 1σ pose errors as functions of the range R (m): along the line of
    sight hypot(σ_d1 · R, σ_d2 · R²) (line fitting, and stereo's R²), across it
    hypot(σ_l0, σ_l1 · R), the rotation vector's components in Σ_R2 σ_a · R; fitted to the
    viewpoint sweep (docs/vision.md)."""

    depth_m_per_m: float
    depth_m_per_m2: float
    lateral_m: float
    lateral_m_per_m: float
    attitude_deg_per_m: tuple[float, float, float]

    def covariance(self, T_r1_from_r2: FloatArray) -> FloatArray:
        """6×6 covariance of a pose measured at ``T_r1_from_r2`` (SupportMeasurement's)."""
        p = np.asarray(T_r1_from_r2, float)[:3, 3]
        r = float(np.linalg.norm(p))
        los = p / r
        P_los = np.outer(los, los)
        var_d = (self.depth_m_per_m * r) ** 2 + (self.depth_m_per_m2 * r * r) ** 2
        var_l = self.lateral_m**2 + (self.lateral_m_per_m * r) ** 2
        C = np.zeros((6, 6))
        C[:3, :3] = var_d * P_los + var_l * (np.eye(3) - P_los)
        C[3:, 3:] = np.diag(np.radians(np.asarray(self.attitude_deg_per_m) * r) ** 2)
        return C


@dataclass(frozen=True)
class SupportMeasurement:
    """What an algorithm extracted from one stereo pair.

    ``corners_left_uv`` / ``corners_right_uv``: P1–P6 in pixels (6, 2); ``corners_xyz``: the
    triangulated P1–P6 in Σ_R1 (6, 3), on the support's centre plane; the poses are Σ_R2 and
    Σ_Cap in Σ_R1 by Eqs. 18–31. Arrays are NaN when the status is not ``ok``.
    """

    status: MeasurementStatus
    T_r1_from_r2: FloatArray = field(default_factory=lambda: np.full((4, 4), np.nan))
    T_r1_from_cap: FloatArray = field(default_factory=lambda: np.full((4, 4), np.nan))
    corners_left_uv: FloatArray = field(default_factory=lambda: np.full((6, 2), np.nan))
    corners_right_uv: FloatArray = field(default_factory=lambda: np.full((6, 2), np.nan))
    corners_xyz: FloatArray = field(default_factory=lambda: np.full((6, 3), np.nan))
    timings_ms: dict[str, float] = field(default_factory=dict)
    detail: str = ""
    # The model check: the largest distance (px, both images) between the measured corners
    # and the support's model corners placed at the measured pose; NaN when not checked.
    residual_px: float = float("nan")
    # 6×6 covariance of the pose of Σ_R2 (``ok`` only, else NaN): position in Σ_R1 (m²),
    # then the rotation vector of R_trueᵀ R_meas in Σ_R2 (rad²), the navigation's residual.
    covariance: FloatArray = field(default_factory=lambda: np.full((6, 6), np.nan))

    @property
    def ok(self) -> bool:
        return self.status is MeasurementStatus.OK
