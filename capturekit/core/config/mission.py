"""The mission records: approach guidance, the capture (arm planner, grasp), navigation and
the closed loop."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from capturekit.core.config.records import Vec3, param
from capturekit.errors import ScenarioError


@dataclass(frozen=True, kw_only=True)
class ApproachConfig:
    desired_position: Vec3 = param(shape=(3,), doc="R1→R2 position at rendezvous (Eq. 49)")
    desired_attitude_deg: Vec3 = param(shape=(3,), doc="R1→R2 attitude at rendezvous (Eq. 49)")
    max_speed: float = param(0.06, gt=0.0, le=1.0, doc="cruise speed of the straight line")
    max_acceleration: float = param(0.01, gt=0.0, le=1.0)
    gnc_rate_hz: float = param(10.0, gt=0.0, le=1000.0)
    position_bandwidth_rad_s: float = param(0.4, gt=0.0, le=10.0)
    attitude_bandwidth_rad_s: float = param(0.5, gt=0.0, le=10.0)
    damping_ratio: float = param(1.0, gt=0.0, le=5.0)
    max_force: float = param(40.0, gt=0.0, doc="per axis, N")
    max_torque: float = param(20.0, gt=0.0, doc="per axis, N·m")
    hold_after_s: float = param(
        0.0, ge=0.0, le=3600.0, doc="no pose fused for this long: hold station (0: never)"
    )


class PlannerKind(enum.Enum):
    """How the arm and the base are planned during the capture (Section 5.3)."""

    CPC = "cpc"  # coordinated: base motion predicted in the arm plan, arm reaction fed forward
    SEPARATED = "separated"  # arm planned on a fixed base, base GNC unaware of the arm
    FREE_FLOATING = "free_floating"  # base left free: the arm plans through its reaction


@dataclass(frozen=True, kw_only=True)
class CaptureArmConfig:
    """The arm's limits, joint servo and planner during the capture (docs/capture.md).

    Table I gives no limits; these are our choices. Joint angles are those of the chain in
    docs/model.md (Θ0 must lie inside the limits).
    """

    joint_min_deg: Vec3 = param(
        (-270.0, -190.0, -170.0, -270.0, -170.0, -270.0), shape=(6,), ge=-720.0, le=720.0
    )
    joint_max_deg: Vec3 = param(
        (270.0, 190.0, 170.0, 270.0, 170.0, 270.0), shape=(6,), ge=-720.0, le=720.0
    )
    max_rate_deg_s: Vec3 = param(
        (8.0, 8.0, 8.0, 10.0, 10.0, 10.0), shape=(6,), gt=0.0, le=360.0, doc="joint rate limits"
    )
    max_acceleration_deg_s2: Vec3 = param(
        (2.0, 2.0, 2.0, 3.0, 3.0, 3.0), shape=(6,), gt=0.0, le=3600.0, doc="planned joint accel."
    )
    servo_natural_frequency_rad_s: float = param(
        20.0, gt=0.0, le=200.0, doc="bandwidth of the computed-torque joint servo"
    )
    servo_damping_ratio: float = param(1.0, gt=0.0, le=5.0)
    pregrasp_standoff: float = param(
        0.15, gt=0.0, le=1.0, doc="pre-grasp pose: the grasp pose moved back along −z_E, m"
    )
    approach_speed: float = param(0.02, gt=0.0, le=1.0, doc="pre-grasp to grasp, m/s")
    approach_acceleration: float = param(0.01, gt=0.0, le=1.0, doc="m/s²")
    position_gain: float = param(2.0, gt=0.0, le=100.0, doc="resolved-rate feedback, 1/s")
    attitude_gain: float = param(2.0, gt=0.0, le=100.0, doc="resolved-rate feedback, 1/s")
    max_ee_speed: float = param(0.1, gt=0.0, le=5.0, doc="commanded end-effector speed, m/s")
    max_ee_rate_deg_s: float = param(10.0, gt=0.0, le=360.0)
    dls_damping: float = param(0.05, ge=0.0, le=1.0, doc="largest damping of the DLS inverse")
    dls_threshold: float = param(
        0.05, gt=0.0, le=10.0, doc="smallest singular value below which damping engages"
    )
    reach_clearance: float = param(
        0.05, ge=0.0, le=1.0, doc="planned clearance from the target, away from the grasp, m"
    )
    base_clearance: float = param(0.02, ge=0.0, le=1.0, doc="planned clearance from the base")
    feedforward_max_force: float = param(
        20.0, ge=0.0, doc="per axis, N: the part of the thrust the CP&C feed-forward may use"
    )
    feedforward_max_torque: float = param(10.0, ge=0.0, doc="per axis, N·m")
    retarget_bandwidth_rad_s: float = param(
        0.5, gt=0.0, le=100.0, doc="filter of the reach's end joints following new estimates"
    )
    retarget_max_rate_deg_s: float = param(
        2.0, gt=0.0, le=90.0, doc="largest rate of the reach's end joints following estimates"
    )

    def validate(self, prefix: str) -> None:
        for i, (lo, hi) in enumerate(zip(self.joint_min_deg, self.joint_max_deg, strict=True)):
            if lo >= hi:
                raise ScenarioError(
                    f"{prefix}.joint_max_deg: expected joint {i + 1}'s maximum > its minimum "
                    f"({lo}), got {hi}"
                )


@dataclass(frozen=True, kw_only=True)
class GraspConfig:
    """When the gripper closes, and when that counts as a capture (docs/capture.md)."""

    position_tolerance: float = param(
        0.01, gt=0.0, le=0.5, doc="Σ_E to the grasp pose (estimate) to close the gripper, m"
    )
    attitude_tolerance_deg: float = param(2.0, gt=0.0, le=90.0)
    linear_speed_tolerance: float = param(
        0.01, gt=0.0, le=1.0, doc="relative speed of Σ_E and the grasp point to close, m/s"
    )
    angular_rate_tolerance_deg_s: float = param(1.0, gt=0.0, le=90.0)
    envelope_position: float = param(
        0.025, gt=0.0, le=0.5, doc="true error within which the closing fingers hold the bar"
    )
    envelope_attitude_deg: float = param(6.0, gt=0.0, le=90.0)
    confidence_sigmas: float = param(
        0.0,
        ge=0.0,
        le=10.0,
        doc="close only if the tolerance plus this many σ of the estimate is within the "
        "envelope (0: off, the estimate taken as exact; docs/capture.md)",
    )
    settle_timeout_s: float = param(
        20.0, gt=0.0, le=600.0, doc="time after the approach to meet the tolerances"
    )


@dataclass(frozen=True, kw_only=True)
class ContactConfig:
    """When the wrist force/torque sensor's reading means a contact: the capture is aborted
    (before the gripper has closed on the bar)."""

    force_threshold_n: float = param(2.0, gt=0.0, le=1000.0, doc="|F| at the wrist, N")
    torque_threshold_nm: float = param(0.5, gt=0.0, le=100.0, doc="|τ| at the wrist, N·m")


@dataclass(frozen=True, kw_only=True)
class CaptureConfig:
    position_threshold: float = param(0.05, gt=0.0, doc="m (Section 6.2.2)")
    attitude_threshold_deg: float = param(3.0, gt=0.0, le=180.0)
    max_measurement_age_s: float = param(
        1.5, gt=0.0, doc="the capture starts only on a pose fused this recently (s)"
    )
    ee_in_cap_position: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="Σ_E in Σ_Cap at the grasp")
    ee_in_cap_attitude_deg: Vec3 = param(
        (0.0, 0.0, -90.0), shape=(3,), doc="Σ_E in Σ_Cap at the grasp (tool along o_Cap)"
    )
    planner: PlannerKind = param(
        PlannerKind.CPC, doc="cpc, separated or free_floating (Section 5.3; docs/capture.md)"
    )
    arm: CaptureArmConfig = param(CaptureArmConfig())
    grasp: GraspConfig = param(GraspConfig())
    contact: ContactConfig = param(ContactConfig())


@dataclass(frozen=True, kw_only=True)
class GyroConfig:
    """Rate gyro of the base: white noise and a random-walk bias, per axis."""

    noise_density_deg_sqrt_s: float = param(0.001, ge=0.0, doc="angle random walk")
    bias_initial_deg_s: float = param(0.005, ge=0.0, doc="1σ of the initial bias")
    bias_walk_deg_s_sqrt_s: float = param(1e-5, ge=0.0, doc="rate random walk of the bias")


@dataclass(frozen=True, kw_only=True)
class CalibrationDriftConfig:
    """How far the base pair may have drifted since its calibration (1σ): the pose error
    it causes, the same in every measurement, is added to the estimate's covariance
    (``core.camera.calibration_drift``); all zero: none."""

    focal_scale_std: float = param(0.0, ge=0.0, le=0.1, doc="relative, all cameras")
    baseline_scale_std: float = param(0.0, ge=0.0, le=0.1, doc="relative, about the midpoint")
    right_attitude_std_deg: Vec3 = param(
        (0.0, 0.0, 0.0), shape=(3,), ge=0.0, le=5.0, doc="the right camera's, its optical axes"
    )


class MeasurementNoise(enum.Enum):
    """Which covariance the navigation filter gives a pose measurement."""

    MEASUREMENT = "measurement"  # the measurement's own 6×6 (the vision's), else the model
    MODEL = "model"  # always the configured model (position_std_m, attitude_std_deg)


class TargetRotationModel(enum.Enum):
    """How the navigation filter predicts the target's rotation between poses."""

    CONSTANT_RATE = "constant_rate"  # its body rate a random walk (a controlled target)
    TORQUE_FREE = "torque_free"  # Euler's equations with target.moments (a dead, tumbling one)


@dataclass(frozen=True, kw_only=True)
class NavigationConfig:
    """The relative-navigation Kalman filter (docs/closed-loop.md)."""

    gyro: GyroConfig = param(GyroConfig())
    calibration_drift: CalibrationDriftConfig = param(CalibrationDriftConfig())
    latency_compensation: bool = param(True, doc="fuse at the image time, re-propagate")
    reference_range_m: float = param(4.6, gt=0.0, doc="range of the vision noise figures")
    position_std_m: Vec3 = param(shape=(3,), gt=0.0, doc="vision 1σ in Σ_R1 at that range")
    attitude_std_deg: Vec3 = param(shape=(3,), gt=0.0, doc="vision 1σ in Σ_R2 at that range")
    min_std_scale: float = param(0.2, gt=0.0, le=1.0, doc="floor of the range scaling")
    measurement_noise: MeasurementNoise = param(
        MeasurementNoise.MEASUREMENT,
        doc="measurement: each pose's own covariance when it has one; model: the above",
    )
    noise_scale_window: int = param(
        40, ge=0, le=100_000, doc="measurements whose innovations scale R (0: R as given)"
    )
    noise_scale_bounds: Vec3 = param(
        (0.1, 10.0), shape=(2,), gt=0.0, le=1e6, doc="smallest and largest scale of R"
    )
    acceleration_noise: float = param(2e-4, ge=0.0, doc="relative acceleration, m/s²/√Hz")
    arm_motion_model: bool = param(
        True, doc="predict the base's translation the arm induces, from the encoders"
    )
    target_rate_noise: float = param(3e-4, ge=0.0, doc="target angular rate, rad/s²/√Hz")
    target_rotation_model: TargetRotationModel = param(
        TargetRotationModel.CONSTANT_RATE,
        doc="constant_rate: the target's rate a random walk; torque_free: Euler's equations",
    )
    initial_velocity_std: float = param(0.05, gt=0.0, doc="m/s")
    initial_rate_std_deg_s: float = param(1.0, gt=0.0)
    gate_probability: float = param(0.9999, gt=0.5, lt=1.0, doc="χ² gate of the innovations")
    max_rejections: int = param(8, ge=1, doc="consecutive rejections before a re-initialisation")
    converged_attitude_std_deg: float = param(
        0.4, gt=0.0, doc="the approach starts once the attitude 1σ is below this"
    )
    converged_velocity_std: float = param(0.002, gt=0.0, doc="… and the velocity 1σ, m/s")

    def validate(self, prefix: str) -> None:
        lo, hi = self.noise_scale_bounds
        if lo > hi:
            raise ScenarioError(
                f"{prefix}.noise_scale_bounds: expected the smallest scale first, got [{lo}, {hi}]"
            )


@dataclass(frozen=True, kw_only=True)
class ClosedLoopConfig:
    duration_s: float = param(gt=0.0, le=3600.0, doc="length of the closed-loop run")
    render_workers: int = param(0, ge=0, le=64, doc="rendering processes (0: one per core)")
