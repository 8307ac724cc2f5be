"""The typed record of a feature algorithm's measurement: one per stereo pair.

The same contract as the support's ``SupportMeasurement`` — a status, a pose, a 6×6
covariance — for the pose of a feature's own frame Σ_F in Σ_R1. Some features do not fix
every degree of freedom (a circle has no roll about its axis): those rotation axes of Σ_F
are flagged ``unobserved``, their variance is ``UNOBSERVED_VARIANCE_RAD2`` (that of an angle
uniform over a full turn) and the reported angle about them is a convention the algorithm
states, not a measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from capturekit.core.camera.measurement import MeasurementStatus
from capturekit.core.spatial.frames import FloatArray

UNOBSERVED_VARIANCE_RAD2 = math.pi**2 / 3.0
"""The variance of an angle about an unobserved axis: uniform over (−π, π]."""


@dataclass(frozen=True)
class FeatureMeasurement:
    """What a feature algorithm extracted from one stereo pair.

    ``T_r1_from_feature``: Σ_F in Σ_R1; ``T_r1_from_cap``: the feature's Σ_Cap at that pose
    (about an unobserved axis, at the reported angle). ``covariance``: position of Σ_F's
    origin in Σ_R1 (m²), then the rotation vector of R_trueᵀ R_meas in Σ_F (rad²). Arrays
    are NaN unless the status is ``ok``.
    """

    status: MeasurementStatus
    feature: str = ""
    T_r1_from_feature: FloatArray = field(default_factory=lambda: np.full((4, 4), np.nan))
    T_r1_from_cap: FloatArray = field(default_factory=lambda: np.full((4, 4), np.nan))
    covariance: FloatArray = field(default_factory=lambda: np.full((6, 6), np.nan))
    unobserved: tuple[bool, bool, bool] = (False, False, False)  # about x_F, y_F, z_F
    residual_px: float = float("nan")  # RMS distance of the edge points from the model
    timings_ms: dict[str, float] = field(default_factory=dict)
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.status is MeasurementStatus.OK

    @property
    def observed_axes(self) -> np.ndarray:
        """(6,) bool: which components of the covariance (position, then rotation) are
        measured."""
        return np.concatenate([np.ones(3, bool), ~np.asarray(self.unobserved, bool)])
