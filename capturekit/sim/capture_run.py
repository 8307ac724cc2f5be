"""One capture on the ground-truth loop: the chaser starts at the desired rendezvous pose,
ideal navigation (``TruthNavigator``), the arm controller starts the capture at once.

``run_capture`` is what the capture tests and ``capturekit.stages.capture_study`` run; the
closed-loop stage wires the same ``ArmController`` and ``ContactMonitor`` to its own
navigation instead.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.arm.capture import chaser_state_at_rendezvous
from capturekit.core.config.scenario import PlannerKind, Scenario, TargetMode
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.spatial.frames import (
    rotation_from_euler_zyx_deg,
    rotation_from_quat_wxyz,
    transform_from_pose,
)
from capturekit.io.scenario_file import load_scenario
from capturekit.sim.arm_control import ArmController, CaptureEvents, CaptureHooks
from capturekit.sim.engine import Simulator


def rendezvous_overrides(scenario: Scenario) -> list[str]:
    """``--set`` overrides that start the chaser at the desired rendezvous pose, moving with
    the target (``core.capture.chaser_state_at_rendezvous``)."""
    state = chaser_state_at_rendezvous(scenario)
    return [f"chaser.initial.{k}={v}" for k, v in state.items()]


def settled_target_overrides(scenario: Scenario) -> list[str]:
    """Overrides for a target already in its steady motion when the capture starts: at
    Ψ_td at rest (three-axis), spinning at its spin rate (spin), or as given (tumbling)."""
    t = scenario.target
    if t.mode is TargetMode.THREE_AXIS:
        att = list(t.three_axis.attitude_deg)
        return [f"target.initial.attitude_deg={att}", "target.initial.rate_deg_s=[0.0, 0.0, 0.0]"]
    if t.mode is TargetMode.SPIN:
        axis = np.asarray(t.spin.axis, dtype=float)
        R = rotation_from_euler_zyx_deg(t.initial.attitude_deg).as_matrix()
        rate = (R @ axis / np.linalg.norm(axis) * t.spin.rate_deg_s).tolist()
        return [f"target.initial.rate_deg_s={rate}"]
    return []


@dataclass(frozen=True)
class CaptureRun:
    """A finished capture run: its events, contacts and the figures of the study table."""

    scenario: Scenario
    truth: TruthTrajectory
    events: CaptureEvents
    contacts: dict[str, Any]  # ContactMonitor.summary()
    # During the capture: with the base following the target, the largest error of R1→R2
    # from the desired rendezvous pose; with the base holding its pose in Σ_O2, the
    # largest change of that pose.
    base_position_disturbance_m: float
    base_attitude_disturbance_deg: float
    wall_time_s: float
    distance_query_ms: float

    def row(self) -> dict[str, Any]:
        e, c = self.events, self.contacts
        return {
            "planner": e.planner,
            "target": self.scenario.target.mode.value,
            "success": e.success,
            "capture_started_s": e.capture_started_s,
            "captured_s": e.captured_s,
            "time_to_capture_s": e.capture_duration_s,
            "ee_error_at_grasp_mm": None
            if e.ee_error_at_grasp_m is None
            else 1e3 * e.ee_error_at_grasp_m,
            "ee_error_at_grasp_deg": e.ee_error_at_grasp_deg,
            "base_position_disturbance_mm": 1e3 * self.base_position_disturbance_m,
            "base_attitude_disturbance_deg": self.base_attitude_disturbance_deg,
            "min_clearance_m": c["min_clearance_m"],
            "min_clearance_bus_m": c["min_clearance_by_target_shape_m"].get("bus"),
            "min_clearance_panel_m": c["min_clearance_by_target_shape_m"].get("panel"),
            "collisions": len(c["collisions"]),
            "failure_reason": e.failure_reason,
        }


def capture_scenario(
    scenario: Scenario, *extra: str, settle_target: bool = True, co_moving: bool = True
) -> Scenario:
    """The scenario with the chaser at the rendezvous pose (and the target settled),
    moving with the target (``co_moving``) or at rest in Σ_O2."""
    from capturekit.core.config.scenario import apply_override, scenario_from_dict
    from capturekit.io.scenario_file import parse_override

    data = scenario.to_dict()
    for item in extra:
        apply_override(data, *parse_override(item))
    sc = scenario_from_dict(data)
    if settle_target:
        for item in settled_target_overrides(sc):
            apply_override(data, *parse_override(item))
        sc = scenario_from_dict(data)
    for item in rendezvous_overrides(sc):
        apply_override(data, *parse_override(item))
    if not co_moving:
        apply_override(data, "chaser.initial.velocity", [0.0, 0.0, 0.0])
        apply_override(data, "chaser.initial.rate_deg_s", [0.0, 0.0, 0.0])
    return scenario_from_dict(data)


class InertialHold:
    """Base control that holds the base's initial pose in Σ_O2 (ideal, from the truth),
    with the approach controller's gains: for captures where the chaser does *not* follow
    the target's rotation, so that the arm alone must track it."""

    def __init__(self, sim: Simulator):
        self._sim = sim
        base, _ = sim.states()
        self._R0 = base.R_o2_from_body.copy()
        self._p0 = base.position_xyz.copy()
        self._cfg = sim.scenario.approach

    def command(self, nav: Any) -> Any:
        from capturekit.core.gnc.control import ChaserCommand

        c, sim = self._cfg, self._sim
        base, _ = sim.states()
        R = base.R_o2_from_body
        wp, wa, z = c.position_bandwidth_rad_s, c.attitude_bandwidth_rad_s, c.damping_ratio
        e_p = self._p0 - base.position_xyz
        f_w = sim.chaser_mass_kg * (wp * wp * e_p - 2.0 * z * wp * base.velocity_xyz)
        e_R = Rotation.from_matrix(self._R0 @ R.T).as_rotvec()
        w_b = R.T @ base.omega_xyz
        t_b = sim.chaser_inertia_base @ (wa * wa * (R.T @ e_R) - 2.0 * z * wa * w_b)
        return ChaserCommand(
            np.clip(R.T @ f_w, -c.max_force, c.max_force), np.clip(t_b, -c.max_torque, c.max_torque)
        )


def run_capture(
    scenario: Scenario,
    planner: PlannerKind | str,
    *,
    duration_s: float = 70.0,
    after_capture_s: float = 2.0,
    base_hold: str = "relative",
) -> CaptureRun:
    """Fly ``scenario`` (already at the rendezvous pose: ``capture_scenario``) with the arm
    controller starting the capture at the first GNC step; the run stops
    ``after_capture_s`` after the capture ends (captured or failed), at most ``duration_s``.

    ``base_hold``: ``"relative"`` — the approach controller keeps the desired rendezvous
    pose relative to the target (the base follows a turning target); ``"inertial"`` — the
    base holds its pose in Σ_O2 (``InertialHold``).
    """
    sc = scenario
    # The contact bookkeeping, the wrist force/torque sensor and the arm on its sensors.
    hooks = CaptureHooks(sc, planner=planner, auto_start=True)
    monitor, arm = hooks.step_monitor, hooks.arm_controller

    # The run lasts as long as the plan needs (a kinematic plan from the initial state:
    # reach, approach, the settling allowance) and ``after_capture_s``, at most duration_s.
    sim = Simulator(_with_duration(sc, duration_s), contact_monitor=monitor, arm_controller=arm)
    assert hooks.arm is not None
    planned = _planned_duration(sim, hooks.arm)
    if planned is not None and planned < duration_s:
        sim = Simulator(_with_duration(sc, planned), contact_monitor=monitor, arm_controller=arm)
    if base_hold == "inertial":
        sim.controller = InertialHold(sim)
    elif base_hold != "relative":
        raise ValueError(f"base_hold: expected 'relative' or 'inertial', got {base_hold!r}")
    t0 = time.perf_counter()
    result = sim.run()
    wall = time.perf_counter() - t0
    ctrl, mon = hooks.arm, hooks.contacts
    assert ctrl is not None and mon is not None
    ev = ctrl.events
    end = ev.captured_s if ev.captured_s is not None else ctrl.planner.events.failed_s
    truth = result.truth
    if end is not None:
        keep = truth.time_s <= end + after_capture_s + 1e-9
        truth = TruthTrajectory(**{k: v[keep] for k, v in truth.__dict__.items()})
    start = ev.capture_started_s if ev.capture_started_s is not None else 0.0
    stop = end if end is not None else float(truth.time_s[-1])
    during = (truth.time_s >= start) & (truth.time_s <= stop)
    if base_hold == "relative":  # the rendezvous pose relative to the target
        ap = sc.approach
        T_des = transform_from_pose(ap.desired_position, ap.desired_attitude_deg)
        dp = np.linalg.norm(truth.r1_r2_position_xyz[during] - T_des[:3, 3], axis=1)
        R = rotation_from_quat_wxyz(truth.r1_r2_quat_wxyz[during])
        da = (Rotation.from_matrix(T_des[:3, :3]).inv() * R).magnitude()
    else:  # the base's pose in Σ_O2 at the start
        p_b = truth.base_position_xyz[during]
        dp = np.linalg.norm(p_b - p_b[0], axis=1)
        R = rotation_from_quat_wxyz(truth.base_quat_wxyz[during])
        da = (R[0].inv() * R).magnitude()
    q_ms = 1e3 * mon.distance_time_s / max(1, mon.distance_queries)
    return CaptureRun(
        scenario=sc,
        truth=truth,
        events=ev,
        contacts=mon.summary(),
        base_position_disturbance_m=float(dp.max()) if dp.size else math.nan,
        base_attitude_disturbance_deg=float(np.degrees(da.max())) if da.size else math.nan,
        wall_time_s=wall,
        distance_query_ms=q_ms,
    )


def _planned_duration(sim: Simulator, ctrl: ArmController) -> float | None:
    """Capture start (0), plus the reach and the approach of a plan made from the initial
    state, plus the settling allowance and 2 s: how long the run needs."""
    from capturekit.core.arm.planner import CapturePhase, CapturePlanner
    from capturekit.core.gnc.control import relative_state

    base, target = sim.states()
    nav = relative_state(base, target, sim.T_base_from_r1, sim.T_target_from_r2)
    planner = CapturePlanner(sim.scenario, ctrl.kind, ctrl.dt)
    planner.start(
        0.0,
        np.radians(sim.scenario.chaser.arm.initial_joint_angles_deg),
        ctrl.estimate_from_nav(nav),
    )
    if planner.phase is CapturePhase.FAILED or planner.reach is None:
        return 1.0
    g = sim.scenario.capture.grasp
    return planner.reach.profile.duration_s + planner.approach.duration_s + g.settle_timeout_s + 2.0


def _with_duration(scenario: Scenario, duration_s: float) -> Scenario:
    from capturekit.core.config.scenario import apply_override, scenario_from_dict

    data = scenario.to_dict()
    apply_override(data, "simulation.duration_s", float(duration_s))
    return scenario_from_dict(data)


def paper_capture_scenario(*extra: str, co_moving: bool = True) -> Scenario:
    """The paper's scenario set up for a capture run (``capture_scenario``)."""
    return capture_scenario(load_scenario(), *extra, co_moving=co_moving)
