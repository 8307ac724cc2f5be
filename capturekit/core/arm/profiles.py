"""Time scaling: rest-to-rest motion profiles with bounded speed and acceleration."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.spatial.frames import FloatArray


@dataclass(frozen=True)
class SmoothProfile:
    """Rest-to-rest motion over a distance with bounded speed and acceleration: cruise at
    ``v`` between two ramps whose acceleration is ``a_peak sin²(π t / t_ramp)`` (smooth, so
    the commanded torques have no steps)."""

    distance: float
    v: float
    t_ramp: float

    @classmethod
    def fit(cls, distance: float, v_max: float, a_max: float) -> SmoothProfile:
        """Shortest such profile with speed ≤ ``v_max`` and peak acceleration ≤ ``a_max``."""
        if distance <= 0.0:
            return cls(0.0, 0.0, 0.0)
        v = v_max
        if distance < 2.0 * v * v / a_max:  # no cruise: the ramps meet
            v = math.sqrt(0.5 * distance * a_max)
        return cls(distance, v, 2.0 * v / a_max)

    @property
    def duration_s(self) -> float:
        return self.distance / self.v + self.t_ramp if self.distance > 0.0 else 0.0

    def at(self, t: float) -> tuple[float, float, float]:
        """(position, speed, acceleration) at time t from the start (held outside)."""
        if self.distance <= 0.0 or t <= 0.0:
            return (
                (0.0, 0.0, 0.0) if t <= 0.0 or self.distance <= 0.0 else (self.distance, 0.0, 0.0)
            )
        T, tr, v = self.duration_s, self.t_ramp, self.v
        if t >= T:
            return self.distance, 0.0, 0.0
        a_peak = 2.0 * v / tr
        w = 2.0 * math.pi / tr

        def ramp(u: float) -> tuple[float, float, float]:
            # Accelerating ramp, u ∈ [0, t_ramp]: a = a_peak sin²(πu/tr).
            acc = 0.5 * a_peak * (1.0 - math.cos(w * u))
            vel = 0.5 * a_peak * (u - math.sin(w * u) / w)
            pos = 0.5 * a_peak * (0.5 * u * u + (math.cos(w * u) - 1.0) / (w * w))
            return pos, vel, acc

        if t < tr:
            return ramp(t)
        if t <= T - tr:
            return 0.5 * v * tr + v * (t - tr), v, 0.0
        pos, vel, acc = ramp(T - t)
        return self.distance - pos, vel, -acc

    def time_at(self, position: float) -> float:
        """Inverse of the profile's position: the time it reaches ``position`` (bisection)."""
        lo, hi = 0.0, self.duration_s
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if self.at(mid)[0] < position:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)


def times_at(profiles: Sequence[SmoothProfile], positions: ArrayLike) -> FloatArray:
    """(n, m) ``profiles[i].time_at(positions[j])``: the same bisection on the same
    arithmetic, all profiles and positions at once (the same floats as ``time_at`` where
    numpy's cosine is the C library's, as on the machines we test on)."""
    D = np.array([p.distance for p in profiles], dtype=float)[:, None]
    V = np.array([p.v for p in profiles], dtype=float)[:, None]
    TR = np.array([p.t_ramp for p in profiles], dtype=float)[:, None]
    x = np.asarray(positions, dtype=float)[None, :]
    moving = D > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        T = np.where(moving, D / V + TR, 0.0)
        a_peak = 2.0 * V / TR
        w = 2.0 * math.pi / TR
    shape = np.broadcast_shapes(D.shape, x.shape)
    D, V, TR, T, a_peak, w, x = (np.broadcast_to(a, shape) for a in (D, V, TR, T, a_peak, w, x))
    lo = np.zeros(shape)
    hi = lo + T
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            below = _positions(mid, D, V, TR, T, a_peak, w) < x
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
    out: FloatArray = 0.5 * (lo + hi)
    return out


def _positions(
    t: FloatArray,
    D: FloatArray,
    V: FloatArray,
    TR: FloatArray,
    T: FloatArray,
    a_peak: FloatArray,
    w: FloatArray,
) -> FloatArray:
    """``SmoothProfile.at(t)[0]`` elementwise (arrays of one shape), branch for branch: the
    cruise everywhere, then the ramps, the end and the start where they apply (the later
    assignments are ``at``'s earlier branches)."""

    def ramp(u: FloatArray, a: FloatArray, w_: FloatArray) -> FloatArray:
        out: FloatArray = 0.5 * a * (0.5 * u * u + (np.cos(w_ * u) - 1.0) / (w_ * w_))
        return out

    pos = 0.5 * V * TR + V * (t - TR)
    down = ~(t <= T - TR)
    pos[down] = D[down] - ramp(T[down] - t[down], a_peak[down], w[down])
    up = t < TR
    pos[up] = ramp(t[up], a_peak[up], w[up])
    end = t >= T
    pos[end] = D[end]
    pos[(D <= 0.0) | (t <= 0.0)] = 0.0
    return pos
