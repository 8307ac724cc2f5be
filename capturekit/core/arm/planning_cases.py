"""Capture-planning problems near the rendezvous pose, for the planner's benchmark and tests.

At the capture's start the chaser is within the capture thresholds of the desired
rendezvous pose (Eq. 49) but not at rest: on the paper run the estimate still closed at
4.4, 3.4, 2.2 and 1.2 cm/s at its four attempts (58.1–61.1 s), the first three refused
(no reach keeps clear of the target predicted 30 s ahead, or the approach leaves the joint
limits), the fourth planned. ``rendezvous_cases`` draws such states from a seed: Σ_R2
within ``offset_m`` and ``attitude_deg`` of the desired pose, closing along x at up to
``closing_speed_m_s`` with small lateral drift and rates, the base moving with the opposite
relative velocity, the arm at Θ0 give or take the servo's hundredths of a degree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capturekit.core.arm.planner import CapturePlanner
from capturekit.core.arm.target_motion import TargetEstimate
from capturekit.core.config.scenario import PlannerKind, Scenario
from capturekit.core.spatial.frames import FloatArray, invert_transform, transform_from_pose
from capturekit.core.spatial.geometry import target_support_frames


@dataclass(frozen=True)
class PlanningCase:
    """One ``CapturePlanner.start``: its arguments and the planner kind."""

    name: str
    kind: PlannerKind
    time_s: float
    q0: FloatArray
    estimate: TargetEstimate
    base_twist_body: FloatArray


def rendezvous_cases(
    scenario: Scenario,
    n: int,
    seed: int,
    *,
    offset_m: float = 0.05,
    attitude_deg: float = 2.0,
    closing_speed_m_s: float = 0.05,
    kinds: tuple[PlannerKind, ...] = (PlannerKind.CPC, PlannerKind.SEPARATED),
) -> list[PlanningCase]:
    """``n`` planning problems near the rendezvous pose (module docstring), the planner
    kinds taken in turn."""
    rng = np.random.default_rng(seed)
    ap = scenario.approach
    frames = target_support_frames(scenario.target)
    T_r2_from_cap = invert_transform(frames.T_points_from_r2) @ frames.T_points_from_cap
    centre_in_cap = invert_transform(frames.T_points_from_cap)[:3, 3]
    theta0 = np.radians(scenario.chaser.arm.initial_joint_angles_deg)
    out = []
    for k in range(n):
        position = np.add(ap.desired_position, rng.uniform(-offset_m, offset_m, 3))
        attitude = np.add(ap.desired_attitude_deg, rng.uniform(-attitude_deg, attitude_deg, 3))
        velocity = np.array([-rng.uniform(0.0, closing_speed_m_s), *rng.uniform(-0.005, 0.005, 2)])
        omega = rng.uniform(-0.003, 0.003, 3)
        t0 = 60.0 + k
        est = TargetEstimate.from_r2(
            t0, transform_from_pose(position, attitude), velocity, omega, T_r2_from_cap,
            centre_in_cap,
        )  # fmt: skip
        base_twist = np.concatenate([-omega, -velocity])
        q0 = theta0 + np.radians(rng.normal(0.0, 0.003, 6))
        kind = kinds[k % len(kinds)]
        out.append(PlanningCase(f"{kind.value} #{k}", kind, t0, q0, est, base_twist))
    return out


CLEARANCE_TOLERANCE_M = 1e-12
"""How far the screened search's reported clearances may be from the reference's (they are
the same distances summed in another order: ~1e-15 m)."""


def same_plan(a: CapturePlanner, b: CapturePlanner) -> bool:
    """Whether two planners started on the same case planned the same: phase and failure
    reason equal, the reach (start, end joints, bias, time scaling) bit for bit, its
    clearances within ``CLEARANCE_TOLERANCE_M``."""
    if a.phase is not b.phase or a.events.failure_reason != b.events.failure_reason:
        return False
    if a.reach is None or b.reach is None:
        return a.reach is None and b.reach is None
    ra, rb = a.reach, b.reach
    joints = all(
        np.array_equal(x, y) for x, y in ((ra.q0, rb.q0), (ra.q1, rb.q1), (ra.bias, rb.bias))
    )
    ca, cb = ra.min_clearance, rb.min_clearance
    clear = all(
        abs(x - y) <= CLEARANCE_TOLERANCE_M
        for x, y in (
            (ca.target_m, cb.target_m),
            (ca.base_m, cb.base_m),
            (ca.grasped_bar_m, cb.grasped_bar_m),
            (ca.other_target_m, cb.other_target_m),
        )
    )
    return joints and clear and (ra.t0_s, ra.profile) == (rb.t0_s, rb.profile)
