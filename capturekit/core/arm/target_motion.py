"""The target's predicted motion relative to the chaser (Σ_Cap in Σ_R1 as a constant screw)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.spatial.frames import (
    FloatArray,
    cross3,
    mat3_array,
    mat3_from_rotvec,
    transform,
)


@dataclass(frozen=True)
class TargetEstimate:
    """What the chaser knows of Σ_Cap at ``time_s``: its pose in Σ_R1 and its rates relative
    to Σ_R1 in R1 axes (the rate of its R1 coordinates; ω of R_r1_cap: Ṙ = [ω]× R), and the
    point the target turns about (its CM, from the target's geometry) in Σ_Cap."""

    time_s: float
    T_r1_from_cap: FloatArray  # (4, 4)
    velocity_in_r1: FloatArray  # (3,) of Σ_Cap's origin
    omega_in_r1: FloatArray  # (3,)
    centre_in_cap: FloatArray  # (3,)

    @classmethod
    def from_r2(
        cls,
        time_s: float,
        T_r1_from_r2: ArrayLike,
        velocity_r2_in_r1: ArrayLike,
        omega_in_r1: ArrayLike,
        T_r2_from_cap: ArrayLike,
        centre_in_cap: ArrayLike,
    ) -> TargetEstimate:
        """From Σ_R2's relative state (what the navigation estimates)."""
        T_r1_from_r2 = np.asarray(T_r1_from_r2, dtype=float)
        T = T_r1_from_r2 @ np.asarray(T_r2_from_cap, dtype=float)
        w = np.asarray(omega_in_r1, dtype=float)
        v = np.asarray(velocity_r2_in_r1, dtype=float) + cross3(w, T[:3, 3] - T_r1_from_r2[:3, 3])
        return cls(time_s, T, v, w.copy(), np.asarray(centre_in_cap, dtype=float))

    def predict_poses(self, times_s: ArrayLike) -> FloatArray:
        """(n, 4, 4) ``T_r1_from_cap`` at several times (``predict``'s poses, vectorised)."""
        tau = np.asarray(times_s, dtype=float) - self.time_s
        R0, p0 = self.T_r1_from_cap[:3, :3], self.T_r1_from_cap[:3, 3]
        w = self.omega_in_r1
        c0 = R0 @ self.centre_in_cap + p0
        v_c = self.velocity_in_r1 + cross3(w, c0 - p0)
        dR = Rotation.from_rotvec(tau[:, None] * w[None, :]).as_matrix()
        out = np.tile(np.eye(4), (len(tau), 1, 1))
        out[:, :3, :3] = dR @ R0
        out[:, :3, 3] = c0 + tau[:, None] * v_c + dR @ (p0 - c0)
        return out

    def predict(self, time_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(T_r1_from_cap, velocity of Σ_Cap's origin, ω) at ``time_s``: the relative motion
        held as a constant screw, the target turning about its centre at ω while the
        centre moves at constant velocity."""
        tau = time_s - self.time_s
        R0, p0 = self.T_r1_from_cap[:3, :3], self.T_r1_from_cap[:3, 3]
        w = self.omega_in_r1
        c0 = R0 @ self.centre_in_cap + p0
        v_c = self.velocity_in_r1 + cross3(w, c0 - p0)
        dR = mat3_array(mat3_from_rotvec((w * tau).tolist()))
        c = c0 + v_c * tau
        p = c + dR @ (p0 - c0)
        return transform(dR @ R0, p), v_c + cross3(w, p - c), w.copy()
