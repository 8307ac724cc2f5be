"""The chaser's closed-loop GNC: sensors → navigation filter → guidance → control → thrusters.

``ClosedLoopGNC`` is the simulator's ``ChaserController`` and, behind the simulator's
sensors (``sim.chaser_sensors.SensedNavigator`` reads the rate gyro), its navigation. At each
GNC instant it takes the gyro's reading, propagates the filter, fuses the vision results
that have arrived, decides the phase, and commands the thrusters (Section 5.1, Fig. 13).
Everything it knows of the truth is what its sensors give: ``update`` takes a
``core.gnc.readings.GyroReading`` and the measurement source's results, nothing else.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.arm.momentum import MomentumModel, chaser_cm_offset
from capturekit.core.camera.calibration_drift import CalibrationDrift
from capturekit.core.config.records import inertia_matrix
from capturekit.core.config.scenario import Scenario
from capturekit.core.gnc.control import (
    ApproachController,
    ChaserCommand,
    HeldPose,
    NavState,
    StraightLineGuidance,
)
from capturekit.core.gnc.navigation import FusionResult, PoseMeasurement, RelativeNavigationFilter
from capturekit.core.gnc.readings import ArmReadings, GyroReading
from capturekit.core.gnc.thrusters import (
    ThrusterCommand,
    ThrusterSet,
    base_angular_acceleration,
)
from capturekit.core.spatial.frames import FloatArray, rotation_from_euler_zyx_deg


class Phase(enum.Enum):
    """Mission phase of the closed loop (docs/closed-loop-schema.md)."""

    ACQUIRE = "acquire"  # no converged estimate yet: thrusters off
    APPROACH = "approach"  # straight-line final approach (Eq. 49)
    STATION_KEEP = "station_keep"  # within the capture thresholds
    HOLD = "hold"  # no pose fused for approach.hold_after_s: the predicted pose held
    CAPTURE = "capture"
    CAPTURED = "captured"


APPROACH_PHASES = tuple(p.value for p in (Phase.APPROACH, Phase.STATION_KEEP, Phase.HOLD))
"""The phases of the approach (closed_loop.parquet's ``phase``): from its start to the
capture's, the span of the approach's tracking errors and NEES."""


@dataclass(frozen=True)
class Arrival:
    """A vision result reaching the GNC: the image time, status and pose (None unless ok)."""

    frame: int
    image_time_s: float
    status: str
    T_r1_from_r2: FloatArray | None
    T_r1_from_cap: FloatArray | None = None
    covariance: FloatArray | None = None  # (6, 6) of T_r1_from_r2, the algorithm's; None: none
    source: str = ""  # what measured it with a far-range backup: "body" or "support"


class MeasurementSource(Protocol):
    """Where the GNC's pose measurements come from (vision in the loop, ideal, recorded)."""

    def arrivals(self, time_s: float) -> Sequence[Arrival]:
        """Results available at ``time_s`` not handed out before, in image order."""
        ...

    def stop_imaging(self, time_s: float) -> None:
        """No image after ``time_s`` is needed (the target is held): the cameras take
        none; the results of those taken before still arrive."""
        ...


CAPTURE_RETRY_S = 1.0
"""Wait before planning the capture again when no reach could be planned."""


class CaptureArm(Protocol):
    """What the GNC needs of the arm's controller (``sim.arm_control.ArmController``)."""

    def start(self, time_s: float, estimate: NavState) -> None: ...

    def base_feedforward(self) -> tuple[FloatArray, FloatArray]: ...

    @property
    def joint_command(self) -> FloatArray: ...

    @property
    def planning_failed(self) -> bool: ...

    @property
    def captured(self) -> bool: ...

    @property
    def failed(self) -> bool: ...


@dataclass
class GncRecord:
    """What the GNC did at one instant (one row of closed_loop.parquet, truth aside)."""

    time_s: float
    phase: Phase
    nav_valid: bool
    T_est: FloatArray  # (4, 4), NaN without an estimate
    velocity_in_r1: FloatArray
    omega_in_r1: FloatArray
    gyro_bias: FloatArray
    std: FloatArray  # (15,) square roots of the covariance diagonal
    pose_cov: FloatArray  # (6, 6) of the output pose
    T_ref: FloatArray
    arrival: Arrival | None
    accepted: bool
    cmd_force: FloatArray
    cmd_torque: FloatArray
    joint_command: FloatArray | None
    thrusters: ThrusterCommand | None
    propellant_kg: float
    gyro_rate: FloatArray = field(default_factory=lambda: np.full(3, np.nan))  # base axes, rad/s
    noise_scale: float = 1.0  # the filter's scale on the measurements' R (noise_scale.py)


def _nan_T() -> FloatArray:
    return np.full((4, 4), np.nan)


class ClosedLoopGNC:
    """Navigator and controller of the closed-loop approach (module doc)."""

    def __init__(
        self,
        scenario: Scenario,
        source: MeasurementSource,
        T_base_from_r1: FloatArray,
        T_target_from_r2: FloatArray,
        mass_kg: float,
        inertia_base: FloatArray,
        latency_compensation: bool | None = None,
        calibration_drift: CalibrationDrift | None = None,
    ):
        """``calibration_drift``: the pose error a drift of the cameras since their
        calibration causes, added to the estimate's covariance (``pose_cov``; the filter's
        own is unchanged: the drift is in the prediction and the measurement alike)."""
        sc = scenario
        self.scenario = sc
        self.source = source
        ctrl_dt = 1.0 / sc.simulation.control_rate_hz
        gnc_every = max(1, round(sc.simulation.control_rate_hz / sc.approach.gnc_rate_hz))
        self.period_s = gnc_every * ctrl_dt
        nav_cfg = sc.navigation
        if (
            latency_compensation is not None
            and latency_compensation != nav_cfg.latency_compensation
        ):
            from dataclasses import replace

            nav_cfg = replace(nav_cfg, latency_compensation=latency_compensation)
        self.filter = RelativeNavigationFilter(
            nav_cfg,
            T_base_from_r1,
            T_target_from_r2,
            sc.vision.latency_s,
            self.period_s,
            target_inertia=inertia_matrix(sc.target.moments, sc.target.products),
        )
        self.thrusters = ThrusterSet(sc.chaser.thrusters, gnc_every, ctrl_dt)
        self.mass_kg = float(mass_kg)
        self.inertia_base = np.asarray(inertia_base, dtype=float)
        self.T_base_from_r1 = np.asarray(T_base_from_r1, float)
        self.T_target_from_r2 = np.asarray(T_target_from_r2, float)
        self.guidance: StraightLineGuidance | None = None
        self.controller: ApproachController | None = None
        self.phase = Phase.ACQUIRE
        self.reached_s: float | None = None
        self.records: list[GncRecord] = []
        self.fusions: list[tuple[Arrival, FusionResult]] = []
        self.arrivals: list[Arrival] = []  # every vision result, ok or not
        self._meas_source = ""  # the source of the last pose (a far-range backup's or "")
        self.propellant_kg = 0.0
        self._accel_body = np.zeros(3)
        self._gyro = np.zeros(3)
        self._pending: GncRecord | None = None
        self._desired = self._desired_T()
        # The arm, when the mission goes on to the capture (set by the closed-loop stage).
        self.arm: CaptureArm | None = None
        self.capture_feedforward = True  # CP&C: the arm's reaction in the base's command
        self.capture_started_s: float | None = None
        self.capture_attempts = 0
        self._T_grasped: FloatArray | None = None
        self._next_capture_try_s = 0.0
        # The chaser's own mass properties and kinematics, for the arm's offset of its CM
        # (navigation.py, "The arm's reaction"): used where the encoders are read.
        self._momentum = MomentumModel(sc.chaser) if nav_cfg.arm_motion_model else None
        self._arm_offset_used = False
        # When a pose was last fused: the capture starts only on a fresh estimate.
        self._last_fused_s = -math.inf
        self.holds: list[tuple[float, float | None]] = []  # (start, end) of each hold
        self._drift = calibration_drift if calibration_drift and calibration_drift.on else None

    def _desired_T(self) -> FloatArray:
        a = self.scenario.approach
        T = np.eye(4)
        T[:3, :3] = rotation_from_euler_zyx_deg(a.desired_attitude_deg).as_matrix()
        T[:3, 3] = a.desired_position
        return T

    def within_thresholds(self, T: FloatArray) -> bool:
        """Whether a pose of Σ_R2 in Σ_R1 is within the capture thresholds of Eq. 49's."""
        c = self.scenario.capture
        d = float(np.linalg.norm(T[:3, 3] - self._desired[:3, 3]))
        ang = float(
            np.degrees(
                np.linalg.norm(
                    Rotation.from_matrix(self._desired[:3, :3].T @ T[:3, :3]).as_rotvec()
                )
            )
        )
        return d <= c.position_threshold and ang <= c.attitude_threshold_deg

    # ---- navigation ------------------------------------------------------------------

    def update(self, gyro: GyroReading, arm: ArmReadings | None = None) -> NavState:
        """The navigation state at the gyro reading's instant (the GNC's rate): the filter
        propagated with the reading, the vision results arrived by then fused, the phase
        decided. The reading, the arm's encoders' (``arm``, where the chaser reads them:
        the arm's reaction on the base in the filter's prediction) and those results are
        all it is given."""
        time_s = gyro.time_s
        self._gyro = np.array(gyro.rate_rad_s)
        f = self.filter
        last: Arrival | None = None
        accepted = False
        if self.phase is Phase.CAPTURED and self._T_grasped is not None:
            # Rigidly joined: the target stays where it was at the grasp, relative to the
            # base; the images (the arm in front of the support) are no longer needed.
            for arrival in self.source.arrivals(time_s):
                last = arrival
                self.arrivals.append(arrival)
            w_b = self._gyro - (f.state.bias if f.state is not None else 0.0)
            nav = NavState(time_s, self._T_grasped.copy(), np.zeros(3), np.zeros(3), w_b)
            self._pending = self._record(time_s, nav, last, accepted)
            return nav
        offset = None
        if arm is not None and self._momentum is not None:
            offset = chaser_cm_offset(self._momentum, arm.joint_angles_rad, arm.joint_rates_rad_s)
            self._arm_offset_used = True
        f.advance(time_s, self._gyro, self._accel_body, offset)
        for arrival in self.source.arrivals(time_s):
            last = arrival
            self.arrivals.append(arrival)
            if arrival.status != "ok" or arrival.T_r1_from_r2 is None:
                continue  # only a verified pose is fused; the filter coasts through the rest
            if arrival.source:
                self._switch_source(arrival.source)
            m = PoseMeasurement(arrival.image_time_s, arrival.T_r1_from_r2, arrival.covariance)
            res = f.fuse(m, time_s, self._gyro, self._accel_body)
            self.fusions.append((arrival, res))
            accepted = accepted or res.accepted
        if not f.initialised:
            nav = NavState(time_s, _nan_T(), np.zeros(3), np.zeros(3), self._gyro, valid=False)
            self._pending = self._record(time_s, nav, last, accepted)
            return nav
        T = f.T_r1_from_r2()
        vel, omega, w_b = f.relative_rates(self._gyro)
        if accepted:
            self._last_fused_s = time_s
        nav = NavState(
            time_s,
            T,
            vel,
            omega,
            w_b,
            base_velocity_in_base=f.base_velocity(),
            pose_cov=self._pose_covariance(T),
        )
        self._decide_phase(nav, accepted)
        self._pending = self._record(time_s, nav, last, accepted)
        return nav

    def _decide_phase(self, nav: NavState, accepted: bool) -> None:
        """The phase at a valid estimate ``nav`` (``accepted``: a pose fused now): the
        approach once converged, holds, the desired pose, the capture's start and end."""
        time_s, T, f = nav.time_s, nav.T_r1_from_r2, self.filter
        if self.guidance is None and self._converged():
            self.guidance = StraightLineGuidance(T, self.scenario.approach, t0_s=time_s)
            self.controller = ApproachController(
                self.guidance, self.scenario.approach, self.mass_kg, self.inertia_base
            )
            self.phase = Phase.APPROACH
        self._hold_or_resume(time_s, T, accepted)
        if self.phase is Phase.APPROACH and self.within_thresholds(T):
            self.phase = Phase.STATION_KEEP
            if self.reached_s is None:
                self.reached_s = time_s
        if (
            self.phase is Phase.STATION_KEEP
            and self.arm is not None
            and time_s >= self._next_capture_try_s - 1e-9
            and time_s - self._last_fused_s <= self.scenario.capture.max_measurement_age_s + 1e-9
        ):
            # Section 6.2.2: within the thresholds, the arm goes for the capture point, on a
            # fresh estimate only (a pose fused within capture.max_measurement_age_s). A
            # reach that cannot be planned yet is tried again as the base settles.
            self.arm.start(time_s, nav)
            self.capture_attempts += 1
            if self.arm.planning_failed:
                self._next_capture_try_s = time_s + CAPTURE_RETRY_S
            else:
                self.phase = Phase.CAPTURE
                self.capture_started_s = time_s
                f.allow_reinitialisation = False
                f.match_noise_scale = False
        if self.phase is Phase.CAPTURE and self.arm is not None and self.arm.captured:
            self.phase = Phase.CAPTURED
            self._T_grasped = T.copy()
            # Joined, the estimate is held: the images from now on would be for nobody.
            self.source.stop_imaging(time_s)

    def _hold_or_resume(self, time_s: float, T: FloatArray, accepted: bool) -> None:
        """Hold station when no pose has been fused for ``approach.hold_after_s`` (the
        support unlit, hidden or out of view): the approach stops where its reference is
        and the chaser keeps that pose relative to the target as the filter predicts it
        (with the torque-free model a tumble's prediction holds for minutes), so that the
        support stays in front of the cameras, turned towards them, until it is seen
        again. Once poses are fused again and the filter has converged, a new straight
        line starts from the estimate."""
        hold_after = self.scenario.approach.hold_after_s
        if (
            self.phase in (Phase.APPROACH, Phase.STATION_KEEP)
            and hold_after > 0.0
            and time_s - self._last_fused_s > hold_after + 1e-9
            and self.guidance is not None
        ):
            self.phase = Phase.HOLD
            self.holds.append((time_s, None))
            hold = HeldPose(self.guidance.T_r1_from_r2(time_s))
            self.controller = ApproachController(
                hold, self.scenario.approach, self.mass_kg, self.inertia_base
            )
        elif self.phase is Phase.HOLD and accepted and self._converged():
            self.phase = Phase.APPROACH
            self.holds[-1] = (self.holds[-1][0], time_s)
            self.guidance = StraightLineGuidance(T, self.scenario.approach, t0_s=time_s)
            self.controller = ApproachController(
                self.guidance, self.scenario.approach, self.mass_kg, self.inertia_base
            )

    def _angular_acceleration(self, th: ThrusterCommand) -> FloatArray | None:
        """The base's angular acceleration over the coming GNC period as the filter's
        prediction uses it (``RelativeNavigationFilter.set_input``: the gyro's rate plus half
        of it times the period is the base's mean rate): from the thrusters' torque segments
        and the chaser's locked inertia (Euler's equation, the gyro's rate less the filter's
        bias). All thrusters open at the period's start, so a segment of torque turns the
        base more than its mean over the period would: each counts with the time left after
        it. None during the capture, where the arm's reaction, which the feed-forward only
        partly cancels, turns the base as much."""
        if self.phase in (Phase.CAPTURE, Phase.CAPTURED) or self.filter.state is None:
            return None
        step = self.thrusters.step_s
        return base_angular_acceleration(
            th.segments,
            step,
            step * self.thrusters.period_steps,
            self.inertia_base,
            self._gyro - self.filter.state.bias,
        )

    def _switch_source(self, source: str) -> None:
        """With a far-range backup: the bus's poses are fused with their own R (their
        covariance already holds the errors that do not average out, which a scale matched
        to the innovations would take away again); at a change of source the scale matched
        on the other one's innovations is forgotten."""
        f = self.filter
        if source != self._meas_source:
            f.noise_scale.reset()
            self._meas_source = source
        if self.phase not in (Phase.CAPTURE, Phase.CAPTURED):
            f.match_noise_scale = source != "body"

    def _pose_covariance(self, T: FloatArray) -> FloatArray:
        """The estimate's 6×6 pose covariance: the filter's, and the cameras' drift's."""
        cov = self.filter.pose_covariance()
        if self._drift is None:
            return cov
        out: FloatArray = cov + self._drift.covariance(T)
        return out

    def _converged(self) -> bool:
        """Whether the filter's attitude and velocity uncertainties allow the approach."""
        s = self.filter.state
        if s is None:
            return False
        c = self.scenario.navigation
        sd = np.sqrt(np.maximum(np.diag(s.cov), 0.0))
        return bool(
            np.degrees(sd[6:9]).max() <= c.converged_attitude_std_deg
            and sd[3:6].max() <= c.converged_velocity_std
        )

    def _record(
        self, t: float, nav: NavState, arrival: Arrival | None, accepted: bool
    ) -> GncRecord:
        f = self.filter
        if f.initialised:
            s = f.state
            assert s is not None
            std = np.sqrt(np.maximum(np.diag(s.cov), 0.0))
            # The navigation state's, where it has one (computed once per instant).
            pose_cov = (
                nav.pose_cov
                if nav.pose_cov is not None
                else self._pose_covariance(nav.T_r1_from_r2)
            )
            bias = s.bias.copy()
        else:
            std = np.full(15, np.nan)
            pose_cov = np.full((6, 6), np.nan)
            bias = np.full(3, np.nan)
        # The controller's reference: the straight line's, or in a hold the held pose.
        T_ref = (
            self.controller.guidance.T_r1_from_r2(t) if self.controller is not None else _nan_T()
        )
        return GncRecord(
            time_s=t,
            phase=self.phase,
            nav_valid=nav.valid,
            T_est=nav.T_r1_from_r2,
            velocity_in_r1=nav.velocity_in_r1 if nav.valid else np.full(3, np.nan),
            omega_in_r1=nav.omega_in_r1 if nav.valid else np.full(3, np.nan),
            gyro_bias=bias,
            std=std,
            pose_cov=pose_cov,
            T_ref=T_ref,
            arrival=arrival,
            accepted=accepted,
            cmd_force=np.zeros(3),
            cmd_torque=np.zeros(3),
            joint_command=self.arm.joint_command if self.arm is not None else None,
            thrusters=None,
            propellant_kg=self.propellant_kg,
            gyro_rate=self._gyro.copy(),  # the reading the filter was given at this instant
            noise_scale=f.noise_scale_used,
        )

    # ---- ChaserController ------------------------------------------------------------

    def command(self, nav: NavState) -> ChaserCommand:
        ff_used = np.zeros(3)
        if not nav.valid or self.controller is None or self.phase is Phase.CAPTURED:
            # Captured: chaser and target are one body; the base stops its relative control.
            force, torque = np.zeros(3), np.zeros(3)
        else:
            cmd = self.controller.command(nav)
            force = np.asarray(cmd.force_base_xyz, float)
            torque = np.asarray(cmd.torque_base_xyz, float)
            if self.phase is Phase.CAPTURE and self.arm is not None and self.capture_feedforward:
                ff_f, ff_t = self.arm.base_feedforward()
                a = self.scenario.approach
                wanted = force + ff_f
                force = np.clip(wanted, -a.max_force, a.max_force)
                torque = np.clip(torque + ff_t, -a.max_torque, a.max_torque)
                ff_used = ff_f - (wanted - force)  # what of the feed-forward survived the clip
        th = self.thrusters.command(force, torque)
        self.propellant_kg += th.propellant_kg
        # The feed-forward cancels the arm's reaction on the base: that part of the thrust
        # does not accelerate the base, and a filter on the base CM must not integrate it.
        # A filter on the chaser's CM (the arm's offset in use) integrates all the thrust:
        # the arm's part of the base's motion is in its offset.
        if self._arm_offset_used:
            ff_used = np.zeros(3)
        self._accel_body = (th.mean_force_xyz - ff_used) / self.mass_kg
        self.filter.set_input(self._gyro, self._accel_body, self._angular_acceleration(th))
        rec = self._pending
        if rec is not None:
            rec.cmd_force, rec.cmd_torque, rec.thrusters = force, torque, th
            rec.propellant_kg = self.propellant_kg
            self.records.append(rec)
            self._pending = None
        return ChaserCommand(
            force_base_xyz=th.mean_force_xyz,
            torque_base_xyz=th.mean_torque_xyz,
            segments=th.segments,
        )
