"""The arm in the simulated loop: its sensors read from DART, its servo, its gripper.

The arm's controller is ``core.arm.servo.ArmServo``, which is handed sensor readings and
the navigation's state only. ``ArmController`` is the simulator's side of it, the arm's
hardware: at each control step it reads the joint encoders (``sim.chaser_sensors``) from
DART's joints and takes the wrist force/torque sensor's reading, hands both to the servo
(``ArmReadings``) and returns the servo's torques; when the servo asks the gripper to
close, it decides by the physics whether the fingers hold the bar (the true Σ_E within
the grasp envelope, ``capture.grasp.envelope_*``) and then joins link 6 to the target with
a ``WeldJointConstraint``. It also keeps the simulator's bookkeeping of the capture (the
true end-effector error, Fig. 19; the contact monitor's records for the report): none of
that reaches the servo.

Interface (what the simulation loop and the closed-loop stage call)::

    hooks = CaptureHooks(scenario, planner="cpc")   # the contact monitor, the wrist sensor
    sim = Simulator(scenario, ..., contact_monitor=hooks.step_monitor,
                    arm_controller=hooks.arm_controller)
    arm = hooks.arm
    # The loop calls, each control step k (t = k·dt):
    #   arm.on_nav(nav)            at each GNC step: the navigation's NavState (target
    #                              estimate, base twist; with auto_start, starts the capture
    #                              within the capture thresholds)
    #   tau = arm.torques(t, q, dq)          joint torques (6,) for this step (q, dq: DART's,
    #                                        which only the encoders read)
    #   f, tau_b = arm.base_feedforward()    CP&C: added to the base command (base axes)
    # Someone (auto_start or the phase logic) calls once:
    #   arm.start(t, nav_or_estimate, planner=None)
    # and reads:
    #   arm.status (ArmStatus), arm.events (CaptureEvents: capture_started_s, captured_s,
    #   success, failure_reason, ...), arm.ee_error_in_cap() (truth, Fig. 19),
    #   arm.joint_command (the planner's joint set point).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import dartpy as dart
import numpy as np

from capturekit.core.arm.capture import T_cap_from_grasp, grasp_error
from capturekit.core.arm.planner import CapturePhase, CapturePlanner
from capturekit.core.arm.servo import ArmServo, ArmStatus
from capturekit.core.arm.target_motion import TargetEstimate
from capturekit.core.config.scenario import PlannerKind, Scenario
from capturekit.core.gnc.control import NavState
from capturekit.core.gnc.readings import ArmReadings
from capturekit.core.spatial.frames import FloatArray, invert_transform
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.sim.arm_model import ArmModel
from capturekit.sim.chaser_sensors import JointEncoders, WristForceTorqueSensor, sensor_rng
from capturekit.sim.contacts import ContactMonitor
from capturekit.sim.hooks import StepMonitors
from capturekit.sim.models import Models

log = logging.getLogger(__name__)

__all__ = ["ArmController", "ArmStatus", "CaptureEvents", "CaptureHooks"]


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
    """The arm's hardware in the loop around its servo (module docstring).

    ``encoders``: the joint encoders (default: the scenario's ``chaser.encoders`` on the
    scenario seed's encoder stream); ``wrist_sensor``: the wrist force/torque sensor, which
    the simulator must also call after each DART step (a ``StepMonitor``); without one the
    servo has no contact sensing. ``contact_monitor`` is the simulator's contact
    bookkeeping: the controller tells it which pair the gripper holds once welded.
    """

    def __init__(
        self,
        scenario: Scenario,
        models: Models,
        *,
        planner: PlannerKind | str | None = None,
        auto_start: bool = False,
        contact_monitor: ContactMonitor | None = None,
        wrist_sensor: WristForceTorqueSensor | None = None,
        encoders: JointEncoders | None = None,
    ):
        self.scenario = scenario
        self.models = models
        kind = PlannerKind(planner) if planner is not None else scenario.capture.planner
        self.dt = 1.0 / scenario.simulation.control_rate_hz
        self.contact_monitor = contact_monitor
        self.wrist_sensor = wrist_sensor
        self.encoders = encoders or JointEncoders(
            scenario.chaser.encoders, sensor_rng(scenario.seed, "encoders")
        )
        # The hold servo's gains: the joints' inertia at the initial state (a design
        # constant of the controller, as the ground-truth loop's JointHold has it).
        M = models.chaser.getMassMatrix()
        self.servo = ArmServo(
            scenario,
            kind,
            self.dt,
            np.diag(M)[6:],
            auto_start=auto_start,
            close_gripper=self._close_gripper,
            dynamics=ArmModel(scenario),  # the servo's own model, fed its readings only
        )
        frames = target_support_frames(scenario.target)
        self.T_target_from_cap = frames.T_points_from_cap
        self.T_cap_from_grasp = T_cap_from_grasp(scenario.capture)
        self.T_link6_from_ee = models.arm.T_link6_from_ee
        self._weld: Any = None
        self._grasp_truth: FloatArray | None = None

    # ---- the servo's interface --------------------------------------------------------

    def read_sensors(
        self, time_s: float, q: FloatArray, dq: FloatArray, wrist: bool = True
    ) -> ArmReadings:
        """The arm's sensors at the control step starting at ``time_s`` (``q``, ``dq``: the
        chaser's 12 DART positions and velocities, which only the encoders see); the wrist
        sensor is read once per control step (``wrist``)."""
        angles, rates = self.encoders.read(q[6:], dq[6:])
        ft = self.wrist_sensor.read(time_s) if wrist and self.wrist_sensor is not None else None
        return ArmReadings(time_s, angles, rates, ft)

    def _first_reading(self, time_s: float) -> None:
        """The encoders' reading for a capture started before the first control step."""
        if self.servo.readings is None:
            chaser = self.models.chaser
            self.servo.readings = self.read_sensors(
                time_s, chaser.getPositions(), chaser.getVelocities(), wrist=False
            )

    def encoder_readings(self, time_s: float) -> ArmReadings:
        """The encoders' latest reading (the last control step's; read at ``time_s`` when
        none was taken yet): what the GNC's navigation is handed of the arm."""
        self._first_reading(time_s)
        readings = self.servo.readings
        assert readings is not None
        return readings

    def torques(self, time_s: float, q: FloatArray, dq: FloatArray) -> FloatArray:
        """Joint torques (6,) for the control step starting at ``time_s``."""
        return self.servo.torques(self.read_sensors(time_s, q, dq))

    def on_nav(self, nav: NavState) -> None:
        self._first_reading(nav.time_s)
        self.servo.on_nav(nav)

    def start(
        self,
        time_s: float,
        estimate: TargetEstimate | NavState,
        planner: PlannerKind | str | None = None,
    ) -> None:
        """Start the capture at ``time_s`` (``ArmServo.start``)."""
        self._first_reading(time_s)
        self.servo.start(time_s, estimate, planner)

    def estimate_from_nav(self, nav: NavState) -> TargetEstimate:
        return self.servo.estimate_from_nav(nav)

    def within_capture_thresholds(self, nav: NavState) -> bool:
        return self.servo.within_capture_thresholds(nav)

    def base_feedforward(self) -> tuple[FloatArray, FloatArray]:
        return self.servo.base_feedforward()

    # ---- grasp: the physics and the bookkeeping ---------------------------------------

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
        """The servo closes the gripper: the fingers hold the bar if the true Σ_E is within
        the envelope they close over; the servo learns which."""
        g = self.scenario.capture.grasp
        err = self.ee_error_in_cap()
        self._grasp_truth = err
        dp, da = float(np.linalg.norm(err[:3])), math.degrees(float(np.linalg.norm(err[3:])))
        if dp > g.envelope_position or da > g.envelope_attitude_deg:
            self.servo.fail(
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
        self.servo.mark_captured(time_s)
        log.info("captured at %.2f s: true end-effector error %.4f m, %.3f°", time_s, dp, da)

    # ---- outputs ----------------------------------------------------------------------

    @property
    def planner(self) -> CapturePlanner:
        return self.servo.planner

    @property
    def kind(self) -> PlannerKind:
        return self.servo.kind

    @property
    def status(self) -> ArmStatus:
        return self.servo.status

    @property
    def joint_command(self) -> FloatArray:
        """The planner's joint set point (rad); Θ0 while holding."""
        return self.servo.joint_command

    @property
    def planning_failed(self) -> bool:
        return self.servo.planning_failed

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
        planner = self.planner
        ev = planner.events
        truth, est = self._grasp_truth, ev.grasp_error_estimate

        def norm_m(e: FloatArray | None) -> float | None:
            return None if e is None else float(np.linalg.norm(e[:3]))

        def norm_deg(e: FloatArray | None) -> float | None:
            return None if e is None else math.degrees(float(np.linalg.norm(e[3:])))

        reason = ev.failure_reason
        if not self.servo.started:
            reason = "capture not started"
        elif reason is None and planner.phase is not CapturePhase.CAPTURED:
            reason = f"capture not finished (still in phase {planner.phase.value})"
        return CaptureEvents(
            planner=self.kind.value,
            capture_started_s=ev.started_s,
            reach_end_s=ev.reach_end_s,
            approach_end_s=ev.approach_end_s,
            captured_s=ev.captured_s,
            success=planner.phase is CapturePhase.CAPTURED,
            failure_reason=None if planner.phase is CapturePhase.CAPTURED else reason,
            ee_error_at_grasp_m=norm_m(truth),
            ee_error_at_grasp_deg=norm_deg(truth),
            ee_error_estimate_m=norm_m(est),
            ee_error_estimate_deg=norm_deg(est),
        )


@dataclass
class CaptureHooks:
    """The simulator's factories for a run with the capture: the contact bookkeeping and
    the wrist force/torque sensor (both called after every DART step, through one
    ``StepMonitors``) and the arm controller with that sensor; the parts built are kept::

        hooks = CaptureHooks(scenario, planner="cpc")
        sim = Simulator(scenario, contact_monitor=hooks.step_monitor,
                        arm_controller=hooks.arm_controller)   # monitor first: the arm uses it
        hooks.arm, hooks.contacts, hooks.wrist
    """

    scenario: Scenario
    planner: PlannerKind | str | None = None
    auto_start: bool = False
    contacts: ContactMonitor | None = None
    wrist: WristForceTorqueSensor | None = None
    arm: ArmController | None = None

    def step_monitor(self, models: Models) -> StepMonitors:
        sc = self.scenario
        self.contacts = ContactMonitor(models)
        self.wrist = WristForceTorqueSensor(
            models, sc.chaser.wrist_sensor, sensor_rng(sc.seed, "wrist")
        )
        return StepMonitors(self.contacts, self.wrist)

    def arm_controller(self, models: Models) -> ArmController:
        self.arm = ArmController(
            self.scenario,
            models,
            planner=self.planner,
            auto_start=self.auto_start,
            contact_monitor=self.contacts,
            wrist_sensor=self.wrist,
        )
        return self.arm
