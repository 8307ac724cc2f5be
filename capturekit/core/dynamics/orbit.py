"""Relative orbital dynamics: Clohessy–Wiltshire (Hill) equations in the target's orbital frame.

Σ_O2 follows Fehse's local orbital frame (ref. 15): x along the orbital velocity (V-bar),
z towards the Earth's centre (R-bar), y = z × x, opposite the orbit normal. For a target on
a circular orbit of mean motion n, a chaser at relative position (x, y, z) accelerates by

    ẍ =  2n ż,    ÿ = −n² y,    z̈ = 3n² z − 2n ẋ

besides its own thrust. These are applied to the simulation as forces, m · a.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.spatial.frames import FloatArray, Vec3


def cw_acceleration(position_xyz: ArrayLike, velocity_xyz: ArrayLike, n_rad_s: float) -> FloatArray:
    """Clohessy–Wiltshire acceleration in Σ_O2 (Coriolis, centrifugal and gravity gradient)."""
    return np.array(
        cw_acceleration_xyz(
            np.asarray(position_xyz, dtype=float).tolist(),
            np.asarray(velocity_xyz, dtype=float).tolist(),
            n_rad_s,
        )
    )


def cw_acceleration_xyz(
    position_xyz: Sequence[float], velocity_xyz: Sequence[float], n_rad_s: float
) -> Vec3:
    """``cw_acceleration`` on plain floats, for the simulation loop (twice a control step,
    where building and unpacking numpy arrays would cost more than the arithmetic)."""
    _x, y, z = position_xyz
    vx, _vy, vz = velocity_xyz
    n2 = n_rad_s * n_rad_s
    return (2.0 * n_rad_s * vz, -n2 * y, 3.0 * n2 * z - 2.0 * n_rad_s * vx)


def cw_state_transition(n_rad_s: float, t_s: float) -> FloatArray:
    """6×6 closed-form CW state transition Φ(t) for [x, y, z, ẋ, ẏ, ż] in Σ_O2 (Fehse 3.25).

    The independent check of the simulated orbital forces.
    """
    n, t = n_rad_s, t_s
    s, c = np.sin(n * t), np.cos(n * t)
    return np.array(
        [
            [1, 0, 6 * (n * t - s), (4 * s - 3 * n * t) / n, 0, 2 * (1 - c) / n],
            [0, c, 0, 0, s / n, 0],
            [0, 0, 4 - 3 * c, 2 * (c - 1) / n, 0, s / n],
            [0, 0, 6 * n * (1 - c), 4 * c - 3, 0, 2 * s],
            [0, -n * s, 0, 0, c, 0],
            [0, 0, 3 * n * s, -2 * s, 0, c],
        ],
        dtype=float,
    )
