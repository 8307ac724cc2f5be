"""Time scaling: rest-to-rest motion profiles with bounded speed and acceleration."""

from __future__ import annotations

import math
from dataclasses import dataclass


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
