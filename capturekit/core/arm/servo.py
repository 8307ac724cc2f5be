"""The arm's controller in the 200 Hz loop, from the chaser's sensors only: hold, capture
(the planner active), grasped.

``ArmServo`` is given, and reads, nothing but

- ``ArmReadings`` at each control step (``torques``): the joint encoders' angles and rates
  and the wrist force/torque sensor's wrench (``core.gnc.readings``);
- the navigation's ``NavState`` at each GNC step (``on_nav``): the target's relative state
  for the planner, and the base's own twist — its angular rate from the gyro (less the
  filter's bias estimate), its velocity from the filter.

Modes. ``HOLD`` holds Θ0 (``core.gnc.control.JointHold`` on the encoders). ``CAPTURE``
(statuses ``REACH``, ``APPROACH``, ``SETTLE``) runs ``core.arm.planner.CapturePlanner`` and a
computed-torque servo on its set point: τ = H_m (Θ̈_d + K_p e + K_d ė) + c_m with the joint
inertia H_m and the Coriolis and centrifugal term c_m of the measured joints and base rate
(``core.arm.dynamics``), clipped to each link's ``max_torque``; with CP&C the planner's
base feed-forward from the same mass-matrix blocks and the navigation's base twist. When
the planner is ready, the servo asks the gripper to close (``close_gripper``, the
hardware's: it reports back ``mark_captured`` or ``fail``). A wrist reading above
``capture.contact``'s thresholds while the arm moves towards the bar is a contact: the
capture is aborted and the arm holds where it is (``FAILED``).

The base's attitude is not needed: every quantity above is in base axes, where the
mass-matrix blocks depend on the joints only and the Coriolis term on the joints and the
base's angular rate (``core.arm.dynamics``); the target's state is relative to Σ_R1.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.arm.dynamics import JointSpaceDynamics, joint_space_dynamics
from capturekit.core.arm.momentum import MomentumModel
from capturekit.core.arm.planner import CapturePhase, CapturePlanner
from capturekit.core.arm.target_motion import TargetEstimate
from capturekit.core.config.scenario import PlannerKind, Scenario
from capturekit.core.gnc.control import JointHold, NavState
from capturekit.core.gnc.readings import ArmReadings, WristWrench
from capturekit.core.spatial.frames import FloatArray, invert_transform, skew, transform_from_pose
from capturekit.core.spatial.geometry import target_support_frames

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

_MOVING = (CapturePhase.REACH, CapturePhase.APPROACH, CapturePhase.SETTLE, CapturePhase.READY)


class ArmServo:
    """Joint torques of the arm from its sensors (module docstring).

    ``hold_joint_inertia`` (6,) sets the hold servo's gains (the joints' inertia at Θ0, a
    design constant); ``close_gripper(time_s)`` is called once when the planner is ready;
    ``dynamics`` evaluates the arm's model at the readings (default
    ``core.arm.dynamics.joint_space_dynamics`` on Table I's chain).
    """

    def __init__(
        self,
        scenario: Scenario,
        planner: PlannerKind,
        control_dt_s: float,
        hold_joint_inertia: ArrayLike,
        *,
        auto_start: bool = False,
        close_gripper: Callable[[float], None] | None = None,
        dynamics: JointSpaceDynamics | None = None,
    ):
        self.scenario = scenario
        self.kind = planner
        self.auto_start = auto_start
        self.dt = float(control_dt_s)
        self._close = close_gripper
        self._hold = JointHold(scenario.chaser.arm, np.asarray(hold_joint_inertia, float))
        self.planner = CapturePlanner(scenario, self.kind, self.dt)
        self.model = MomentumModel(scenario.chaser)
        model = self.model
        self.dynamics: JointSpaceDynamics = dynamics or (
            lambda q, qd, w: joint_space_dynamics(model, q, qd, w)
        )
        frames = target_support_frames(scenario.target)
        self.T_r2_from_cap = invert_transform(frames.T_points_from_r2) @ frames.T_points_from_cap
        cfg = scenario.capture.arm
        wn, z = cfg.servo_natural_frequency_rad_s, cfg.servo_damping_ratio
        self._kp, self._kd = wn * wn, 2.0 * z * wn
        self._tau_max = np.array([link.max_torque for link in scenario.chaser.arm.links])
        ap = scenario.approach
        self._T_r1_r2_desired = transform_from_pose(ap.desired_position, ap.desired_attitude_deg)
        self.status = ArmStatus.HOLD
        self._started = False
        self._ff = (np.zeros(3), np.zeros(3))
        self.readings: ArmReadings | None = None  # the last control step's
        self.nav: NavState | None = None  # the last valid navigation state
        self.contact: tuple[float, WristWrench] | None = None  # the reading that aborted

    # ---- the navigation's state -------------------------------------------------------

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

    def _capture_point_std(self, nav: NavState) -> tuple[float, float] | None:
        """(m, rad) the largest 1σ of the estimated capture point's position (Σ_R1 axes)
        and of Σ_Cap's attitude, from the navigation's covariance of Σ_R2's pose; None
        without one. The point's error is δp + R̂ (δθ × l), l its place in Σ_R2."""
        C = nav.pose_cov
        if C is None or not np.all(np.isfinite(C)):
            return None
        R = np.asarray(nav.T_r1_from_r2, float)[:3, :3]
        lever = self.T_r2_from_cap[:3, 3]
        J = np.hstack([np.eye(3), -R @ skew(lever)])
        C_pos = J @ C @ J.T
        pos = math.sqrt(max(float(np.linalg.eigvalsh(C_pos)[-1]), 0.0))
        att = math.sqrt(max(float(np.linalg.eigvalsh(C[3:, 3:])[-1]), 0.0))
        return pos, att

    def base_twist(self) -> FloatArray:
        """The base's twist ``[ω; v]`` in base axes from the last navigation state: the
        gyro's rate less the estimated bias, the filter's velocity (zeros before any)."""
        nav = self.nav
        if nav is None:
            return np.zeros(6)
        v = nav.base_velocity_in_base
        return np.concatenate(
            [np.asarray(nav.omega_base_in_base, float), np.zeros(3) if v is None else v]
        )

    def within_capture_thresholds(self, nav: NavState) -> bool:
        """Whether the estimated R1→R2 pose is within the capture thresholds (Sec. 6.2.2)."""
        c = self.scenario.capture
        T = nav.T_r1_from_r2
        dp = float(np.linalg.norm(T[:3, 3] - self._T_r1_r2_desired[:3, 3]))
        dR = self._T_r1_r2_desired[:3, :3].T @ T[:3, :3]
        da = math.degrees(float(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec())))
        return dp <= c.position_threshold and da <= c.attitude_threshold_deg

    def on_nav(self, nav: NavState) -> None:
        """Each navigation update: the base's twist and a new target estimate; with
        ``auto_start``, start the capture once the estimate is within the thresholds."""
        if not nav.valid:
            return
        self.nav = nav
        if self._started:
            self.planner.update_target(self.estimate_from_nav(nav))
            if self.scenario.capture.grasp.confidence_sigmas > 0.0:
                # Only where the gripper's confidence test is on (it reads no σ when off).
                self.planner.estimate_std = self._capture_point_std(nav)
        elif self.auto_start and self.within_capture_thresholds(nav):
            self.start(nav.time_s, nav)

    # ---- the capture ------------------------------------------------------------------

    def start(
        self,
        time_s: float,
        estimate: TargetEstimate | NavState,
        planner: PlannerKind | str | None = None,
    ) -> None:
        """Start the capture at ``time_s`` from the joints the encoders last read.

        A start whose planning failed (the arm never moved) may be tried again later, from
        a better estimate: ``planning_failed`` tells.
        """
        if self._started and not self.planning_failed:
            return
        if self.readings is None:
            raise RuntimeError("the arm's servo has no encoder reading yet")
        if self._started or (planner is not None and PlannerKind(planner) is not self.kind):
            self.kind = PlannerKind(planner) if planner is not None else self.kind
            self.planner = CapturePlanner(self.scenario, self.kind, self.dt)
        est = self.estimate_from_nav(estimate) if isinstance(estimate, NavState) else estimate
        self._started = True
        self.planner.start(time_s, self.readings.joint_angles_rad, est, self.base_twist())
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

    def mark_captured(self, time_s: float) -> None:
        """The gripper holds the bar."""
        self.planner.mark_captured(time_s)
        self.status = ArmStatus.CAPTURED

    def fail(self, time_s: float, reason: str) -> None:
        self.planner.fail(time_s, reason)
        self.status = ArmStatus.FAILED

    # ---- the loop's calls -------------------------------------------------------------

    def torques(self, readings: ArmReadings) -> FloatArray:
        """Joint torques (6,) for the control step starting at ``readings.time_s``."""
        self.readings = readings
        q, qd = readings.joint_angles_rad, readings.joint_rates_rad_s
        if self.status is ArmStatus.HOLD:
            return self._hold.torques(q, qd)
        time_s = readings.time_s
        V_b = self.base_twist()
        inertia, c_m = self.dynamics(q, qd, V_b[:3])
        self._check_wrist(readings)
        q_d, qd_d, qdd_d = self.planner.step(
            time_s, q, qd, None if self.kind is PlannerKind.SEPARATED else inertia, V_b
        )
        if self.planner.phase is CapturePhase.READY and self._close is not None:
            self._close(time_s)
        self.status = _STATUS.get(self.planner.phase, self.status)
        ff = self.planner.feedforward_wrench()
        self._ff = (ff[3:].copy(), ff[:3].copy())
        e = (q_d - q + np.pi) % (2.0 * np.pi) - np.pi
        acc = qdd_d + self._kp * e + self._kd * (qd_d - qd)
        out: FloatArray = np.clip(inertia.H_m @ acc + c_m, -self._tau_max, self._tau_max)
        return out

    def _check_wrist(self, readings: ArmReadings) -> None:
        """Abort the capture on a wrist reading above the contact thresholds."""
        w = readings.wrist
        if w is None or self.planner.phase not in _MOVING:
            return
        c = self.scenario.capture.contact
        f, tau = w.force_magnitude_n, w.torque_magnitude_nm
        if f > c.force_threshold_n or tau > c.torque_threshold_nm:
            self.contact = (readings.time_s, w)
            self.fail(
                readings.time_s,
                f"contact: wrist force {f:.2f} N, torque {tau:.3f} N·m at "
                f"{readings.time_s:.3f} s (thresholds {c.force_threshold_n:g} N, "
                f"{c.torque_threshold_nm:g} N·m)",
            )

    def base_feedforward(self) -> tuple[FloatArray, FloatArray]:
        """(force, torque) on the base, base axes at its CM: the CP&C feed-forward of the
        arm's reaction for this step (zeros for ``separated`` and outside the capture)."""
        return self._ff

    # ---- outputs ----------------------------------------------------------------------

    @property
    def joint_command(self) -> FloatArray:
        """The planner's joint set point (rad); Θ0 while holding."""
        sp = self.planner.setpoint
        if sp is None or self.status is ArmStatus.HOLD:
            return self._hold.setpoint_rad.copy()
        return sp[0].copy()

    @property
    def started(self) -> bool:
        return self._started

    @property
    def planning_failed(self) -> bool:
        """The capture was started but no reach could be planned: the arm has not moved."""
        return (
            self._started
            and self.planner.phase is CapturePhase.FAILED
            and self.planner.reach is None
        )
