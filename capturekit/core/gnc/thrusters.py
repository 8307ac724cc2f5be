"""Thruster management: force and torque commands to on/off thrusters (PWM, minimum impulse).

Each GNC period the wanted body wrench is allocated to the thrusters by non-negative least
squares (at most six thrusters fire, never an opposing pair), saturated by scaling the whole
allocation (the wrench keeps its direction), and turned into on-times: pulse-width
modulation within the period, on-times on the control step's grid, none shorter than the
minimum on-time. What a thruster could not deliver (a pulse below the minimum, the rounding
to the grid) is carried into its next period (sigma-delta modulation), so that small
corrections are not lost in the dead band. All thrusters open at the start of the period;
``ThrusterCommand.segments`` lists the piecewise-constant wrench until the last one closes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import nnls

from capturekit.core.config.scenario import ThrustersConfig
from capturekit.core.spatial.frames import FloatArray
from capturekit.errors import ScenarioError

G0_M_S2 = 9.80665

Segment = tuple[int, tuple[float, float, float], tuple[float, float, float]]
"""(control steps, force, torque): a constant body wrench (N, N·m) for that many steps."""


@dataclass(frozen=True)
class ThrusterCommand:
    """One GNC period of thrusting."""

    on_steps: tuple[int, ...]  # control steps each thruster is open, from the period's start
    segments: tuple[Segment, ...]
    mean_force_xyz: FloatArray  # (3,) body, N: the period's impulse / its length
    mean_torque_xyz: FloatArray  # (3,) body, N·m
    propellant_kg: float  # used in this period


class ThrusterSet:
    """A layout of on/off thrusters on the base and its management (see the module doc)."""

    def __init__(self, config: ThrustersConfig, period_steps: int, step_s: float):
        self.config = config
        self.period_steps = int(period_steps)
        self.step_s = float(step_s)
        units = config.units
        pos = np.array([u.position for u in units], dtype=float)
        dirs = np.array([u.direction for u in units], dtype=float)
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        self.positions_xyz = pos
        self.directions_xyz = dirs
        # Wrench per newton of each thruster: [f; r × f], body axes about the base CM.
        self.wrench_per_n = np.vstack([dirs.T, np.cross(pos, dirs).T])  # (6, n)
        self.force_n = config.force_n
        self.min_on_steps = max(1, int(np.ceil(config.min_on_time_s / step_s - 1e-9)))
        self._carry_ns = np.zeros(len(units))  # N·s owed to each thruster
        self._check_controllable()

    @property
    def count(self) -> int:
        return self.wrench_per_n.shape[1]

    def _check_controllable(self) -> None:
        """Every ± axis of force and torque must be reachable with thrusters on."""
        for k in range(6):
            for sign in (1.0, -1.0):
                w = np.zeros(6)
                w[k] = sign
                _, residual = nnls(self.wrench_per_n, w)
                if residual > 1e-6:
                    axis = ("+" if sign > 0 else "-") + ("fx", "fy", "fz", "tx", "ty", "tz")[k]
                    raise ScenarioError(
                        f"chaser.thrusters.units: the layout cannot produce {axis}, "
                        f"got {self.count} thrusters"
                    )

    def allocate(self, force_xyz: ArrayLike, torque_xyz: ArrayLike) -> FloatArray:
        """Thrust of each thruster (N, continuous, ≤ force_n) for a body wrench."""
        w = np.concatenate([np.asarray(force_xyz, float), np.asarray(torque_xyz, float)])
        u, _ = nnls(self.wrench_per_n, w)
        peak = float(u.max()) if u.size else 0.0
        if peak > self.force_n:
            u *= self.force_n / peak
        return np.asarray(u)

    def command(self, force_xyz: ArrayLike, torque_xyz: ArrayLike) -> ThrusterCommand:
        """On-times for one period, the wrench segments and the propellant used."""
        u = self.allocate(force_xyz, torque_xyz)
        period_s = self.period_steps * self.step_s
        wanted_ns = u * period_s + self._carry_ns
        step_ns = self.force_n * self.step_s
        steps = np.floor(wanted_ns / step_ns + 0.5).astype(int)
        steps = np.clip(steps, 0, self.period_steps)
        steps[steps < self.min_on_steps] = 0
        self._carry_ns = wanted_ns - steps * step_ns
        # An owed impulse never exceeds one full period (a saturated thruster drops the rest).
        self._carry_ns = np.clip(self._carry_ns, -period_s * self.force_n, period_s * self.force_n)
        on = tuple(int(s) for s in steps)
        impulse_ns = steps * step_ns
        mean_w = self.wrench_per_n @ impulse_ns / period_s
        return ThrusterCommand(
            on_steps=on,
            segments=self._segments(steps),
            mean_force_xyz=mean_w[:3],
            mean_torque_xyz=mean_w[3:],
            propellant_kg=float(impulse_ns.sum() / (self.config.isp_s * G0_M_S2)),
        )

    def _segments(self, steps: np.ndarray) -> tuple[Segment, ...]:
        out: list[Segment] = []
        start = 0
        for end in sorted({int(s) for s in steps if s > 0}):
            on = steps >= end
            w = self.wrench_per_n @ (on * self.force_n)
            f = (float(w[0]), float(w[1]), float(w[2]))
            t = (float(w[3]), float(w[4]), float(w[5]))
            out.append((end - start, f, t))
            start = end
        return tuple(out)


def segment_turn(segments: tuple[Segment, ...], step_s: float, period_s: float) -> FloatArray:
    """∫₀ᵀ ∫₀ᵗ τ(s) ds dt over one period T of the segments' torque (N·m·s², body axes):
    divided by the inertia, the angle the torque turns the base by beyond its rate at the
    period's start. All thrusters open at the start, so a segment counts with the time left
    after it, not half the period."""
    turn = np.zeros(3)
    t = 0.0
    for steps, _, torque in segments:
        length = steps * step_s
        turn += np.asarray(torque, float) * length * (period_s - t - 0.5 * length)
        t += length
    return turn


def base_angular_acceleration(
    segments: tuple[Segment, ...],
    step_s: float,
    period_s: float,
    inertia: FloatArray,
    rate_rad_s: FloatArray,
) -> FloatArray:
    """The constant angular acceleration (rad/s², body axes) that turns the base over one
    period as the segments' torque and the gyroscopic term do (``segment_turn``; Euler's
    equation with the locked inertia at the period's start rate): half of it times the
    period, added to the start rate, is the base's mean rate over the period."""
    w = np.asarray(rate_rad_s, float)
    gyroscopic = 0.5 * period_s * period_s * -np.cross(w, inertia @ w)
    turn = segment_turn(segments, step_s, period_s)
    return np.asarray(2.0 * np.linalg.solve(inertia, turn + gyroscopic) / period_s**2)
