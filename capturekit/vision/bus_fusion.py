"""A far support pose made precise by the bus's contour (Section 4.2's main-body contour).

Far away the support's edges fix its attitude less well: at 5.5–8 m and twice the paper's
noise its fit's 1σ reaches 0.5–0.9° about the axes in its plane, and the precision test
(``verify``) refuses it. The bus the support stands on is a second, independent
measurement of the same rigid pose: its outline's edges, much longer than the bars'. So
where a support fit passes every test but the precision, ``subpixel`` asks ``BusFusion``:

1. the bus's box is fitted from the pose the support's fit gives it (``body_contour``'s
   model fit and verification, ``BodyContourAlgorithm.refine_from``: no detection, no
   mirror check, no symmetry to choose, since the start decides them), its covariance the
   contour's own (the fit's, inflated, with its floor for the errors that do not average
   out) carried to Σ_R2 (``contour_handover.body_to_r2``);
2. the two poses must agree: their difference within χ²₆ at 0.999 of the sum of their
   covariances (a wrong support pose puts the bus where the images have none, or where
   its fit disagrees);
3. the measurement is their covariance-weighted mean, and its covariance the information
   of both; the precision test is then applied to that.

Nothing changes where the support alone is precise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.spatial.frames import FloatArray, invert_transform, transform
from capturekit.vision.interface import VisionContext

# χ²₆ at 0.999: two measurements of one pose that differ by more are not of one pose.
CONSISTENT_CHI2 = 22.46


@dataclass(frozen=True)
class Fused:
    """The fused pose of Σ_R2 in Σ_R1, its covariance (position in Σ_R1, rotation in Σ_R2's
    axes) and the two measurements' disagreement (χ², 6 dof)."""

    T_r1_from_r2: FloatArray
    covariance: FloatArray
    chi2: float


class BusFusion:
    """The bus's contour fitted about a support pose, and the two fused (module doc)."""

    def __init__(self, ctx: VisionContext):
        from capturekit.core.config.features import FeatureConfig
        from capturekit.vision.features.contour import BodyContourAlgorithm
        from capturekit.vision.features.interface import FeatureContext

        feature = FeatureConfig(kind="body_contour", name="bus")
        size = tuple(float(x) for x in ctx.bus_size_m)
        fctx = FeatureContext(
            ctx.calibration, ctx.width_px, ctx.height_px, feature, np.eye(4), size
        )
        self._contour = BodyContourAlgorithm(fctx)
        self.T_bus_from_r2 = np.asarray(ctx.T_bus_from_r2, float)
        self._T_r2_from_bus = invert_transform(self.T_bus_from_r2)

    @staticmethod
    def of(ctx: VisionContext) -> BusFusion | None:
        """The fusion for the context's bus; None where its size is not known."""
        return BusFusion(ctx) if np.all(np.asarray(ctx.bus_size_m, float) > 0.0) else None

    def fuse(
        self,
        left: np.ndarray,
        right: np.ndarray,
        T_r1_from_r2: FloatArray,
        covariance: FloatArray,
        sun_direction_r1: FloatArray | None = None,
    ) -> Fused | None:
        """The support's pose and covariance fused with the bus's (module doc); None where
        the bus's fit does not verify or the two disagree."""
        from capturekit.vision.features.contour_handover import body_to_r2

        T_s, C_s = np.asarray(T_r1_from_r2, float), np.asarray(covariance, float)
        m = self._contour.refine_from(left, right, T_s @ self._T_r2_from_bus, sun_direction_r1)
        if not m.ok:
            return None
        T_b, C_b = body_to_r2(m, self.T_bus_from_r2)
        R_s = T_s[:3, :3]
        d = np.concatenate(
            [T_b[:3, 3] - T_s[:3, 3], Rotation.from_matrix(R_s.T @ T_b[:3, :3]).as_rotvec()]
        )
        S = C_s + C_b
        chi2 = float(d @ np.linalg.solve(S, d))
        if not chi2 <= CONSISTENT_CHI2:
            return None
        K = C_s @ np.linalg.inv(S)
        step = K @ d
        C = C_s - K @ C_s
        R = R_s @ Rotation.from_rotvec(step[3:]).as_matrix()
        return Fused(transform(R, T_s[:3, 3] + step[:3]), 0.5 * (C + C.T), chi2)
