"""The reach (joint space): arm limits, the bowed joint path and its time scaling, IK branches."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from capturekit.core.arm.clearance import Clearance
from capturekit.core.arm.jacobians import ik_newton, ik_newton_batch
from capturekit.core.arm.kinematics import ArmGeometry, solve_ik
from capturekit.core.arm.profiles import SmoothProfile
from capturekit.core.config.scenario import CaptureArmConfig
from capturekit.core.spatial.frames import FloatArray


@dataclass(frozen=True)
class ArmLimits:
    q_min: FloatArray
    q_max: FloatArray
    qd_max: FloatArray
    qdd_max: FloatArray

    @classmethod
    def from_config(cls, cfg: CaptureArmConfig) -> ArmLimits:
        return cls(
            q_min=np.radians(cfg.joint_min_deg),
            q_max=np.radians(cfg.joint_max_deg),
            qd_max=np.radians(cfg.max_rate_deg_s),
            qdd_max=np.radians(cfg.max_acceleration_deg_s2),
        )

    def limit_rates(
        self, qd_prev: FloatArray, qd: FloatArray, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """(rates, their change from ``qd_prev``): ``qd`` scaled into the rate limits, then
        its change over ``dt`` into the acceleration limits, each keeping its direction."""
        scale = float(np.min(self.qd_max / np.maximum(np.abs(qd), 1e-12)))
        if scale < 1.0:
            qd = qd * scale
        dqd = qd - qd_prev
        a_scale = float(np.min(self.qdd_max * dt / np.maximum(np.abs(dqd), 1e-12)))
        if a_scale < 1.0:
            dqd = dqd * a_scale
        out: FloatArray = qd_prev + dqd
        return out, dqd


@dataclass(frozen=True)
class ReachPlan:
    """q(t) = q0 + s(t)·(q1 − q0) + sin(π s(t))·bias, s from a ``SmoothProfile`` of length 1."""

    t0_s: float
    q0: FloatArray
    q1: FloatArray
    bias: FloatArray
    profile: SmoothProfile
    min_clearance: Clearance

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.profile.duration_s

    def at(
        self, time_s: float, q1_rate: FloatArray | None = None, q1_acc: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(q, q̇, q̈) at ``time_s``, with the end joints ``q1`` moving at ``q1_rate`` and
        ``q1_acc`` (re-targeting) if given."""
        s, sd, sdd = self.profile.at(time_s - self.t0_s)
        q, qd, qdd = self.at_progress(s, sd, sdd)
        if q1_rate is not None and q1_acc is not None:
            qd = qd + s * q1_rate
            qdd = qdd + 2.0 * sd * q1_rate + s * q1_acc
        return q, qd, qdd

    def at_progress(
        self, s: float, sd: float = 0.0, sdd: float = 0.0
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        d = self.q1 - self.q0
        sn, cs = math.sin(math.pi * s), math.cos(math.pi * s)
        dq_ds = d + math.pi * cs * self.bias
        d2q_ds2 = -(math.pi**2) * sn * self.bias
        return self.q0 + s * d + sn * self.bias, dq_ds * sd, dq_ds * sdd + d2q_ds2 * sd * sd


def reach_profile(delta: FloatArray, bias: FloatArray, limits: ArmLimits) -> SmoothProfile | None:
    """Fastest s-profile whose joint rates and accelerations stay within the limits.

    |dq/ds| ≤ |Δ| + π|b| and |d²q/ds²| ≤ π²|b| bound q̇ = q' ṡ and q̈ = q' s̈ + q'' ṡ².
    """
    g1 = np.abs(delta) + math.pi * np.abs(bias)
    g2 = math.pi**2 * np.abs(bias)
    if g1.max() < 1e-12:
        return SmoothProfile(0.0, 0.0, 0.0)
    sd_max = float(np.min(limits.qd_max / np.maximum(g1, 1e-12)))
    # Share the acceleration budget: the ramp's peak s̈ and the centripetal q'' ṡ² term.
    for _ in range(30):
        room = limits.qdd_max - g2 * sd_max * sd_max
        if room.min() > 0.2 * limits.qdd_max.min():
            break
        sd_max *= 0.8
    else:
        return None
    sdd_max = float(np.min(room / np.maximum(g1, 1e-12)))
    return SmoothProfile.fit(1.0, sd_max, sdd_max)


def reach_profiles(
    deltas: FloatArray, biases: FloatArray, limits: ArmLimits
) -> list[SmoothProfile | None]:
    """``reach_profile`` of each row of ``deltas`` and ``biases`` (n, 6), the same floats:
    the same elementwise arithmetic and minima on all rows at once, the back-off loop on
    the rows still in it."""
    g1 = np.abs(deltas) + math.pi * np.abs(biases)
    g2 = math.pi**2 * np.abs(biases)
    g1_floor = np.maximum(g1, 1e-12)
    sd = np.min(limits.qd_max / g1_floor, axis=1)
    room = np.empty_like(g1)
    settled = np.zeros(len(g1), dtype=bool)
    floor = 0.2 * limits.qdd_max.min()
    for _ in range(30):
        r = limits.qdd_max - g2 * sd[:, None] * sd[:, None]
        ok = ~settled & (r.min(axis=1) > floor)
        room[ok] = r[ok]
        settled |= ok
        if settled.all():
            break
        sd = np.where(settled, sd, sd * 0.8)
    sdd = np.min(room / g1_floor, axis=1)
    still = g1.max(axis=1) < 1e-12
    return [
        SmoothProfile(0.0, 0.0, 0.0)
        if z
        else SmoothProfile.fit(1.0, float(v), float(a))
        if done
        else None
        for z, done, v, a in zip(
            still.tolist(), settled.tolist(), sd.tolist(), sdd.tolist(), strict=True
        )
    ]


def wrap_joints_near(q: FloatArray, ref: FloatArray, limits: ArmLimits) -> list[FloatArray]:
    """Representations of q (mod 2π per joint) within the limits: for joints 2–6 the one
    nearest ``ref``; for joint 1 the nearest two (both ways round)."""
    options: list[list[float]] = []
    for j in range(6):
        cands = [
            q[j] + 2.0 * math.pi * k
            for k in range(-3, 4)
            if limits.q_min[j] <= q[j] + 2.0 * math.pi * k <= limits.q_max[j]
        ]
        cands.sort(key=lambda x, j=j: abs(x - ref[j]))  # type: ignore[misc]
        options.append(cands[: 2 if j == 0 else 1])
    if any(not o for o in options):
        return []
    return [np.array(c) for c in itertools.product(*options)]


def ik_candidates(
    arm: ArmGeometry,
    goal: FloatArray,
    q0: FloatArray,
    limits: ArmLimits,
    *,
    batched: bool = True,
) -> list[FloatArray]:
    """Joint solutions of the pose ``goal`` (base frame) within the limits, near ``q0``: Newton
    from ``q0``, its elbow/wrist flips and seeded random starts, each wrapped near ``q0``.

    ``batched`` runs the Newton steps of all seeds at once (``ik_newton_batch``, the same
    floats as one seed at a time, which ``batched=False`` does: the reference)."""
    seeds = [q0]
    for d1, flip in itertools.product((0.0, math.pi), (False, True)):
        s = q0.copy()
        s[0] += d1
        if flip:
            s[3] += math.pi
            s[4] = -s[4]
            s[5] += math.pi
        seeds.append(s)
    rng = np.random.default_rng(0)
    seeds += list(rng.uniform(-math.pi, math.pi, (8, 6)))
    solved = _newton_from_seeds(arm, goal, seeds) if batched else _newton_each(arm, goal, seeds)
    sols: list[FloatArray] = []
    for q in solved:
        w = (q + math.pi) % (2.0 * math.pi) - math.pi
        if not (_near_any(w, sols) if batched else any(np.allclose(w, s, atol=1e-3) for s in sols)):
            sols.append(w)
    out: list[FloatArray] = []
    for s in sols:
        out.extend(wrap_joints_near(s, q0, limits))
    return out


def _near_any(w: FloatArray, sols: list[FloatArray]) -> bool:
    """``any(np.allclose(w, s, atol=1e-3) for s in sols)`` in one numpy expression (the
    same test, |w − s| ≤ 1e-3 + 1e-5 |s| in every joint, for finite angles)."""
    if not sols:
        return False
    S = np.array(sols)
    return bool(np.any(np.all(np.abs(w - S) <= 1e-3 + 1e-5 * np.abs(S), axis=1)))


def _newton_each(arm: ArmGeometry, goal: FloatArray, seeds: list[FloatArray]) -> list[FloatArray]:
    """The seeds' IK solutions, in seed order: 40 damped Newton steps, 5 more, then least
    squares where those leave more than 1e-9 (seeds that do not converge are dropped)."""
    out = []
    for seed in seeds:
        q, dp, dr = ik_newton(arm, goal, seed, iterations=40, damping=0.05)
        if dp > 1e-3 or dr > 1e-3:
            continue
        q, dp, dr = ik_newton(arm, goal, q, iterations=5)
        if dp > 1e-9 or dr > 1e-9:
            q, dp, dr = solve_ik(arm, goal, q)
        if dp > 1e-6 or dr > 1e-6:
            continue
        out.append(q)
    return out


def _newton_from_seeds(
    arm: ArmGeometry, goal: FloatArray, seeds: list[FloatArray]
) -> list[FloatArray]:
    """``_newton_each`` with the Newton steps of all seeds in one batch."""
    q, dp, dr = ik_newton_batch(arm, goal, np.array(seeds), iterations=40, damping=0.05)
    near = (dp <= 1e-3) & (dr <= 1e-3)
    q, dp, dr = ik_newton_batch(arm, goal, q[near], iterations=5)
    out = []
    for qi, dpi, dri in zip(q, dp.tolist(), dr.tolist(), strict=True):
        if dpi > 1e-9 or dri > 1e-9:
            qi, dpi, dri = solve_ik(arm, goal, qi)
        if dpi > 1e-6 or dri > 1e-6:
            continue
        out.append(qi)
    return out
