"""The arm's controller inside the 200 Hz loop: hold, capture (planner active), grasped.

Interface (what the simulation loop and the closed-loop stage call)::

    arm = ArmController(scenario, sim.models, planner="cpc", contact_monitor=monitor)
    sim = Simulator(scenario, ..., arm_controller=arm, contact_monitor=monitor)
    # The loop calls, each control step k (t = k·dt):
    #   arm.on_nav(nav)            at each GNC step: the navigation's NavState (target
    #                              estimate; with auto_start, starts the capture within
    #                              the capture thresholds)
    #   tau = arm.torques(t, q, dq)          joint torques (6,) for this step
    #   f, tau_b = arm.base_feedforward()    CP&C: added to the base command (base axes)
    # Someone (auto_start or the phase logic) calls once:
    #   arm.start(t, nav_or_estimate, planner=None)
    # and reads:
    #   arm.status (ArmStatus), arm.events (CaptureEvents: capture_started_s, captured_s,
    #   success, failure_reason, ...), arm.ee_error_in_cap() (truth, Fig. 19),
    #   arm.joint_command (the planner's joint set point).

Modes. ``HOLD`` is today's ``JointHold`` (the same torques, bit for bit). ``CAPTURE``
(statuses ``REACH``, ``APPROACH``, ``SETTLE``) runs ``core.arm.planner.CapturePlanner`` and a
computed-torque servo on its set point: τ = H_m (Θ̈_d + K_p e + K_d ė) + c_m with DART's
joint-space inertia H_m and Coriolis term c_m, clipped to each link's ``max_torque``.
When the planner is ready, the gripper closes: if the true Σ_E is within the grasp envelope
(``capture.grasp.envelope_*``) of the grasp pose, a ``WeldJointConstraint`` joins link 6 to
the target (``CAPTURED``: the joints are then held); if not, the capture fails. An
unexpected contact reported by the ``ContactMonitor`` during the capture aborts it.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass
from typing import Any

import dartpy as dart
import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.arm.capture import T_cap_from_grasp, grasp_error
from capturekit.core.arm.momentum import ChaserInertia
from capturekit.core.arm.planner import CapturePhase, CapturePlanner
from capturekit.core.arm.target_motion import TargetEstimate
from capturekit.core.config.scenario import PlannerKind, Scenario
from capturekit.core.gnc.control import JointHold, NavState
from capturekit.core.spatial.frames import FloatArray, invert_transform, transform_from_pose
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.sim.contacts import ContactMonitor
from capturekit.sim.models import Models

log = logging.getLogger(__name__)


class ArmStatus(enum.Enum):
    HOLD = "hold"  # Θ0 held, no capture started
    REACH = "reach"
    APPROACH = "approach"
    SETTLE = "settle"
    CAPTURED = "captured"  # gripper closed on the bar, welded to the target
    FAILED = "failed"  # capture given up; the joints are held where they were


_STATUS = {
    CapturePhase.REACH: ArmStatus.REACH,
    CapturePhase.APPROACH: ArmStatus.APPROACH,
    CapturePhase.SETTLE: ArmStatus.SETTLE,
    CapturePhase.READY: ArmStatus.SETTLE,
    CapturePhase.CAPTURED: ArmStatus.CAPTURED,
    CapturePhase.FAILED: ArmStatus.FAILED,
}


@dataclass(frozen=True)
class CaptureEvents:
    """The capture's outcome (the arm's part of events.json)."""

    planner: str
    capture_started_s: float | None
    reach_end_s: float | None
    approach_end_s: float | None
    captured_s: float | None
    success: bool
    failure_reason: str | None
    ee_error_at_grasp_m: float | None  # truth, when the gripper closed
    ee_error_at_grasp_deg: float | None
    ee_error_estimate_m: float | None  # what the chaser believed when it closed
    ee_error_estimate_deg: float | None

    @property
    def capture_duration_s(self) -> float | None:
        if self.captured_s is None or self.capture_started_s is None:
            return None
        return self.captured_s - self.capture_started_s

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["capture_duration_s"] = self.capture_duration_s
        return d


class ArmController:
    """Joint torques of the arm in the loop (module docstring)."""

    def __init__(
        self,
        scenario: Scenario,
        models: Models,
        *,
        planner: PlannerKind | str | None = None,
        auto_start: bool = False,
        contact_monitor: ContactMonitor | None = None,
    ):
        self.scenario = scenario
        self.models = models
        self.kind = PlannerKind(planner) if planner is not None else scenario.capture.planner
        self.auto_start = auto_start
        self.contact_monitor = contact_monitor
        sim = scenario.simulation
        self.dt = 1.0 / sim.control_rate_hz
        M = models.chaser.getMassMatrix()
        self._hold = JointHold(scenario.chaser.arm, np.diag(M)[6:])
        self._hold_torques = self._hold.torques
        self.planner = CapturePlanner(scenario, self.kind, self.dt)
        frames = target_support_frames(scenario.target)
        self.T_target_from_cap = frames.T_points_from_cap
        self.T_r2_from_cap = invert_transform(frames.T_points_from_r2) @ frames.T_points_from_cap
        self.T_cap_from_grasp = T_cap_from_grasp(scenario.capture)
        self.T_link6_from_ee = models.arm.T_link6_from_ee
        cfg = scenario.capture.arm
        wn, z = cfg.servo_natural_frequency_rad_s, cfg.servo_damping_ratio
        self._kp, self._kd = wn * wn, 2.0 * z * wn
        self._tau_max = np.array([link.max_torque for link in scenario.chaser.arm.links])
        ap = scenario.approach
        self._T_r1_r2_desired = transform_from_pose(ap.desired_position, ap.desired_attitude_deg)
        self.status = ArmStatus.HOLD
        self._started = False
        self._weld: Any = None
        self._grasp_truth: FloatArray | None = None
        self._contacts_seen = 0
        self._ff = (np.zeros(3), np.zeros(3))

    # ---- starting and the target estimate ---------------------------------------------

    def estimate_from_nav(self, nav: NavState) -> TargetEstimate:
        """Σ_Cap's estimate from the navigation's Σ_R2 state."""
        return TargetEstimate.from_r2(
            nav.time_s,
            nav.T_r1_from_r2,
            nav.velocity_in_r1,
            nav.omega_in_r1,
            self.T_r2_from_cap,
            self.planner.centre_in_cap,
        )

    def start(
        self,
        time_s: float,
        estimate: TargetEstimate | NavState,
        planner: PlannerKind | str | None = None,
    ) -> None:
        """Start the capture at ``time_s`` from the arm's current joints.

        A start whose planning failed (the arm never moved) may be tried again later, from
        a better estimate: ``planning_failed`` tells.
        """
        if self._started and not self.planning_failed:
            return
        if self._started or (planner is not None and PlannerKind(planner) is not self.kind):
            self.kind = PlannerKind(planner) if planner is not None else self.kind
            self.planner = CapturePlanner(self.scenario, self.kind, self.dt)
        est = self.estimate_from_nav(estimate) if isinstance(estimate, NavState) else estimate
        q = np.asarray(self.models.chaser.getPositions()[6:], dtype=float)
        self._started = True
        self._contacts_seen = len(self.contact_monitor.contacts) if self.contact_monitor else 0
        self.planner.start(time_s, q, est, self._base_twist_body())
        self.status = _STATUS[self.planner.phase]
        if self.planner.phase is CapturePhase.FAILED:
            log.info("capture not planned: %s", self.planner.events.failure_reason)
        else:
            r = self.planner.reach
            assert r is not None
            log.info(
                "capture (%s) started at %.2f s: reach %.1f s to the pre-grasp pose, "
                "planned clearance %.3f m",
                self.kind.value,
                time_s,
                r.profile.duration_s,
                r.min_clearance.target_m,
            )

    def _base_twist_body(self) -> FloatArray:
        """The base's twist ``[ω; v]`` in base axes (the simulator's truth; the closed loop
        has it from its gyros and navigation)."""
        dq = self.models.chaser.getVelocities()
        R_wb = self.models.base.getWorldTransform().rotation()
        return np.concatenate([R_wb.T @ dq[:3], R_wb.T @ dq[3:6]])

    def update_target(self, estimate: TargetEstimate | NavState) -> None:
        est = self.estimate_from_nav(estimate) if isinstance(estimate, NavState) else estimate
        if self._started:
            self.planner.update_target(est)

    def within_capture_thresholds(self, nav: NavState) -> bool:
        """Whether the estimated R1→R2 pose is within the capture thresholds (Sec. 6.2.2)."""
        c = self.scenario.capture
        T = nav.T_r1_from_r2
        dp = float(np.linalg.norm(T[:3, 3] - self._T_r1_r2_desired[:3, 3]))
        dR = self._T_r1_r2_desired[:3, :3].T @ T[:3, :3]
        da = math.degrees(float(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec())))
        return dp <= c.position_threshold and da <= c.attitude_threshold_deg

    def on_nav(self, nav: NavState) -> None:
        """Each navigation update: new target estimate; with ``auto_start``, start the
        capture once the estimate is within the capture thresholds."""
        if not nav.valid:
            return
        if self._started:
            self.update_target(nav)
        elif self.auto_start and self.within_capture_thresholds(nav):
            self.start(nav.time_s, nav)

    # ---- the loop's calls -------------------------------------------------------------

    def torques(self, time_s: float, q: FloatArray, dq: FloatArray) -> FloatArray:
        """Joint torques (6,) for the control step starting at ``time_s``; ``q``, ``dq``
        are the chaser's 12 positions and velocities (DART's order)."""
        if self.status is ArmStatus.HOLD:
            return self._hold_torques(q[6:], dq[6:])
        chaser = self.models.chaser
        M = chaser.getMassMatrix()
        R_wb = self.models.base.getWorldTransform().rotation()
        inertia = ChaserInertia.from_world(M, R_wb)
        V_b = np.concatenate([R_wb.T @ dq[:3], R_wb.T @ dq[3:6]])
        self._check_contacts(time_s)
        q_d, qd_d, qdd_d = self.planner.step(
            time_s, q[6:], dq[6:], None if self.kind is PlannerKind.SEPARATED else inertia, V_b
        )
        if self.planner.phase is CapturePhase.READY:
            self._close_gripper(time_s)
        self.status = _STATUS.get(self.planner.phase, self.status)
        ff = self.planner.feedforward_wrench()
        self._ff = (ff[3:].copy(), ff[:3].copy())
        e = (q_d - q[6:] + np.pi) % (2.0 * np.pi) - np.pi
        acc = qdd_d + self._kp * e + self._kd * (qd_d - dq[6:])
        tau = inertia.H_m @ acc + chaser.getCoriolisForces()[6:]
        out: FloatArray = np.clip(tau, -self._tau_max, self._tau_max)
        return out

    def base_feedforward(self) -> tuple[FloatArray, FloatArray]:
        """(force, torque) on the base, base axes at its CM: the CP&C feed-forward of the
        arm's reaction for this step (zeros for ``separated`` and outside the capture)."""
        return self._ff

    # ---- grasp and contacts -----------------------------------------------------------

    def T_cap_from_ee(self) -> FloatArray:
        """The true Σ_E in the true Σ_Cap now."""
        T_o2_from_ee = self.models.links[5].getTransform().matrix() @ self.T_link6_from_ee
        T_o2_from_cap = self.models.target_body.getTransform().matrix() @ self.T_target_from_cap
        out: FloatArray = invert_transform(T_o2_from_cap) @ T_o2_from_ee
        return out

    def ee_error_in_cap(self) -> FloatArray:
        """True Σ_E relative to the grasp pose: [position m; rotation vector rad], Σ_Cap
        axes (zero at the grasp; Fig. 19)."""
        return grasp_error(self.T_cap_from_ee(), self.T_cap_from_grasp)

    def _close_gripper(self, time_s: float) -> None:
        g = self.scenario.capture.grasp
        err = self.ee_error_in_cap()
        self._grasp_truth = err
        dp, da = float(np.linalg.norm(err[:3])), math.degrees(float(np.linalg.norm(err[3:])))
        if dp > g.envelope_position or da > g.envelope_attitude_deg:
            self.planner.fail(
                time_s,
                f"gripper closed off the bar: true end-effector error {dp:.4f} m, {da:.2f}° "
                f"(envelope {g.envelope_position} m, {g.envelope_attitude_deg}°)",
            )
            return
        m = self.models
        self._weld = dart.constraint.WeldJointConstraint(m.links[5], m.target_body)
        solver = m.world.getConstraintSolver()
        solver.addConstraint(self._weld)
        # The closed fingers hold the bar: link 6 and the target no longer collide.
        solver.getCollisionOption().collisionFilter.addBodyNodePairToBlackList(
            m.links[5], m.target_body
        )
        if self.contact_monitor is not None:
            self.contact_monitor.ignore(m.links[5].getName(), m.target_body.getName())
        self.planner.mark_captured(time_s)
        log.info("captured at %.2f s: true end-effector error %.4f m, %.3f°", time_s, dp, da)

    def _check_contacts(self, time_s: float) -> None:
        mon = self.contact_monitor
        if mon is None or self.planner.phase in (CapturePhase.CAPTURED, CapturePhase.FAILED):
            return
        new = mon.contacts[self._contacts_seen :]
        self._contacts_seen = len(mon.contacts)
        for c in new:
            if c.body_b == "target" or c.body_a == "target":
                self.planner.fail(
                    time_s,
                    f"contact {c.shape_a}–{c.shape_b} ({c.body_a}–{c.body_b}) at "
                    f"{c.time_s:.3f} s, depth {c.depth_m:.4f} m",
                )
                return

    # ---- outputs ----------------------------------------------------------------------

    @property
    def joint_command(self) -> FloatArray:
        """The planner's joint set point (rad); Θ0 while holding."""
        sp = self.planner.setpoint
        if sp is None or self.status is ArmStatus.HOLD:
            return self._hold.setpoint_rad.copy()
        return sp[0].copy()

    @property
    def planning_failed(self) -> bool:
        """The capture was started but no reach could be planned: the arm has not moved."""
        return (
            self._started
            and self.planner.phase is CapturePhase.FAILED
            and self.planner.reach is None
        )

    @property
    def captured(self) -> bool:
        return self.status is ArmStatus.CAPTURED

    @property
    def failed(self) -> bool:
        return self.status is ArmStatus.FAILED

    @property
    def welded(self) -> bool:
        return self._weld is not None

    @property
    def events(self) -> CaptureEvents:
        ev = self.planner.events
        truth, est = self._grasp_truth, ev.grasp_error_estimate

        def norm_m(e: FloatArray | None) -> float | None:
            return None if e is None else float(np.linalg.norm(e[:3]))

        def norm_deg(e: FloatArray | None) -> float | None:
            return None if e is None else math.degrees(float(np.linalg.norm(e[3:])))

        reason = ev.failure_reason
        if not self._started:
            reason = "capture not started"
        elif reason is None and self.planner.phase is not CapturePhase.CAPTURED:
            reason = f"capture not finished (still in phase {self.planner.phase.value})"
        return CaptureEvents(
            planner=self.kind.value,
            capture_started_s=ev.started_s,
            reach_end_s=ev.reach_end_s,
            approach_end_s=ev.approach_end_s,
            captured_s=ev.captured_s,
            success=self.planner.phase is CapturePhase.CAPTURED,
            failure_reason=None if self.planner.phase is CapturePhase.CAPTURED else reason,
            ee_error_at_grasp_m=norm_m(truth),
            ee_error_at_grasp_deg=norm_deg(truth),
            ee_error_estimate_m=norm_m(est),
            ee_error_estimate_deg=norm_deg(est),
        )
