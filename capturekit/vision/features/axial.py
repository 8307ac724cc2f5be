"""The measurement of a feature with an axis of symmetry (a nozzle's cone, a boom's rod):
Σ_F from a fitted origin and axis, its roll about the axis a stated convention, and the
6×6 covariance from the fit's five parameters (``FeatureMeasurement``'s contract)."""

from __future__ import annotations

import numpy as np

from capturekit.core.camera.feature_measurement import (
    UNOBSERVED_VARIANCE_RAD2,
    FeatureMeasurement,
)
from capturekit.core.camera.measurement import MeasurementStatus
from capturekit.core.spatial.frames import FloatArray, cross3, transform


def frame_about_axis(origin: FloatArray, axis: FloatArray, ref: FloatArray) -> FloatArray:
    """Σ_F at ``origin`` with z_F = ``axis`` and x_F along ``ref`` projected on the plane
    normal to it (Σ_R1's +y where ``ref`` is along the axis)."""
    z = np.asarray(axis, float)
    r = np.asarray(ref, float)
    x = r - (r @ z) * z
    if np.linalg.norm(x) < 0.1 * np.linalg.norm(r):
        r = np.array([0.0, 1.0, 0.0])
        x = r - (r @ z) * z
    x /= np.linalg.norm(x)
    return transform(np.column_stack([x, cross3(z, x), z]), origin)


def axial_measurement(
    name: str,
    T: FloatArray,
    basis: tuple[FloatArray, FloatArray],
    covariance5: FloatArray,
    T_feature_from_cap: FloatArray | None,
    residual_px: float,
    timings_ms: dict[str, float],
    detail: str,
) -> FeatureMeasurement:
    """The ``ok`` measurement of Σ_F = ``T`` fitted in five parameters (origin in Σ_R1, the
    axis's tilts along ``basis``; ``covariance5``): the roll about z_F unobserved."""
    x, y, z = T[:3, 0], T[:3, 1], T[:3, 2]
    # A tilt t·e moves z by ω × z with ω = z × e · t: as rotations about x_F and y_F.
    G = np.zeros((6, 5))
    G[:3, :3] = np.eye(3)
    for j, e in ((3, basis[0]), (4, basis[1])):
        omega = cross3(z, e)
        G[3, j], G[4, j] = omega @ x, omega @ y
    cov = G @ covariance5 @ G.T
    cov[5, :] = cov[:, 5] = 0.0
    cov[5, 5] = UNOBSERVED_VARIANCE_RAD2
    T_cap = T @ T_feature_from_cap if T_feature_from_cap is not None else np.full((4, 4), np.nan)
    return FeatureMeasurement(
        MeasurementStatus.OK,
        name,
        T,
        T_cap,
        cov,
        (False, False, True),
        residual_px,
        timings_ms,
        detail,
    )
