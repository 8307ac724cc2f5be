"""The scenario: every physical and pipeline parameter of a mission, as typed records.

The values live in TOML files under ``pipelines/`` (``paper2010.toml`` is the paper's
case); this module only defines their shape, units and valid ranges. Units are SI unless
the key says otherwise (``_deg``, ``_deg_s``, ``_hz``, ``_km``, ``_px``).
"""

from __future__ import annotations

import enum
import hashlib
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from capturekit.core.config.records import build, param, to_plain
from capturekit.errors import ScenarioError

Vec3 = tuple[float, ...]


class OrbitModel(enum.Enum):
    """Relative orbital dynamics applied to the chaser."""

    CW = "cw"  # Clohessy–Wiltshire (Hill) forces in the target's orbital frame
    NONE = "none"  # free space: no orbital forces


class TargetMode(enum.Enum):
    """How the target's attitude controller behaves (Section 6.1, Target Controller)."""

    THREE_AXIS = "three_axis"
    SPIN = "spin"
    TUMBLING = "tumbling"


class MountFrame(enum.Enum):
    """Frame a camera is mounted on."""

    R1 = "r1"  # chaser rendezvous frame (base stereo cameras)
    E = "e"  # end-effector frame (end-effector binocular cameras)


@dataclass(frozen=True, kw_only=True)
class ScenarioMeta:
    name: str = param(doc="short name, used for run folders")
    description: str = param("", doc="free text")
    seed: int = param(0, ge=0, doc="master seed of every random stream of a run")


@dataclass(frozen=True, kw_only=True)
class OrbitConfig:
    model: OrbitModel = param(OrbitModel.CW)
    altitude_km: float = param(35786.0, gt=100.0, doc="circular orbit altitude of the target")
    earth_radius_km: float = param(6378.137, gt=0.0)
    gravitational_parameter: float = param(3.986004418e14, gt=0.0, doc="μ in m³/s²")

    @property
    def mean_motion_rad_s(self) -> float:
        """Orbital rate n of the target's circular orbit."""
        a_m = (self.earth_radius_km + self.altitude_km) * 1e3
        return float(np.sqrt(self.gravitational_parameter / a_m**3))


@dataclass(frozen=True, kw_only=True)
class SimulationConfig:
    duration_s: float = param(gt=0.0, le=3600.0, doc="length of the ground-truth run")
    control_rate_hz: float = param(200.0, gt=0.0, le=5000.0, doc="one truth row per control step")
    physics_substeps: int = param(1, ge=1, le=100, doc="DART steps per control step")


@dataclass(frozen=True, kw_only=True)
class BaseConfig:
    mass: float = param(gt=0.0)
    moments: Vec3 = param(shape=(3,), gt=0.0, doc="Ixx Iyy Izz about the CM, kg·m²")
    products: Vec3 = param(shape=(3,), doc="Ixy Ixz Iyz, tensor entries, kg·m²")
    size: Vec3 = param(shape=(3,), gt=0.0, doc="box extents along x, y, z")
    joint1_offset: Vec3 = param(shape=(3,), doc="b_0: base CM to joint 1, base frame")
    r1_offset: Vec3 = param(shape=(3,), doc="base CM to the origin of Σ_R1 (Eq. 44)")

    def validate(self, prefix: str) -> None:
        _check_inertia(f"{prefix}.moments", self.moments, self.products)


@dataclass(frozen=True, kw_only=True)
class LinkConfig:
    name: str = param()
    mass: float = param(gt=0.0)
    a: Vec3 = param(shape=(3,), doc="joint i to the link's CM, link frame i")
    b: Vec3 = param(shape=(3,), doc="link CM to joint i+1 (or the end-effector), link frame i")
    moments: Vec3 = param(shape=(3,), gt=0.0, doc="Ixx Iyy Izz about the CM, link frame i")
    products: Vec3 = param(shape=(3,), doc="Ixy Ixz Iyz, tensor entries")
    zero_rotation_deg: Vec3 = param(
        shape=(3,), doc="Z-Y-X Euler angles of link frame i in frame i-1 at θ_i = 0"
    )
    radius: float = param(0.05, gt=0.0, le=0.5, doc="radius of the link's cylinder shapes")
    max_torque: float = param(50.0, gt=0.0, doc="joint torque limit, N·m")

    def validate(self, prefix: str) -> None:
        _check_inertia(f"{prefix}.moments", self.moments, self.products)


@dataclass(frozen=True, kw_only=True)
class ArmConfig:
    links: tuple[LinkConfig, ...] = param(count=6)
    initial_joint_angles_deg: tuple[float, ...] = param(shape=(6,), ge=-360.0, le=360.0)
    hold_natural_frequency_rad_s: float = param(
        20.0, gt=0.0, le=200.0, doc="bandwidth of the joint servo holding Θ0"
    )
    hold_damping_ratio: float = param(1.0, gt=0.0, le=5.0)


@dataclass(frozen=True, kw_only=True)
class InitialState:
    position: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="CM in Σ_O2, m")
    attitude_deg: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="Z-Y-X Euler angles in Σ_O2")
    velocity: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="CM velocity in Σ_O2, m/s")
    rate_deg_s: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="angular rate, Σ_O2 axes")


@dataclass(frozen=True, kw_only=True)
class ThrusterUnit:
    position: Vec3 = param(shape=(3,), doc="nozzle in the base CM frame, m")
    direction: Vec3 = param(shape=(3,), doc="direction of the force on the base (unit)")

    def validate(self, prefix: str) -> None:
        if float(np.linalg.norm(self.direction)) < 1e-9:
            raise ScenarioError(f"{prefix}.direction: expected a non-zero vector, got [0, 0, 0]")


@dataclass(frozen=True, kw_only=True)
class ThrustersConfig:
    """On/off reaction thrusters of the base (docs/closed-loop.md)."""

    force_n: float = param(gt=0.0, le=1000.0, doc="thrust of one thruster")
    min_on_time_s: float = param(0.01, ge=0.0, le=1.0, doc="minimum impulse bit / thrust")
    isp_s: float = param(220.0, gt=0.0, le=5000.0, doc="specific impulse")
    units: tuple[ThrusterUnit, ...] = param()

    def validate(self, prefix: str) -> None:
        if len(self.units) < 6:
            raise ScenarioError(
                f"{prefix}.units: expected at least 6 thrusters, got {len(self.units)}"
            )


@dataclass(frozen=True, kw_only=True)
class GripperConfig:
    """A two-finger gripper on link 6 (not in the paper; docs/capture.md).

    Σ_E is the grasp centre: the palm sits ``palm_offset`` behind it along −z_E, and two
    fingers reach from the palm along +z_E either side of the y_E = 0 plane, open by
    ``finger_gap`` from Σ_E's z axis to each finger's inner face. At the grasp pose the bar
    lies along x_E between the fingers.
    """

    palm_offset: float = param(0.03, gt=0.0, le=0.5, doc="Σ_E to the palm face along −z_E, m")
    finger_length: float = param(0.06, gt=0.0, le=0.5, doc="from the palm along +z_E, m")
    finger_gap: float = param(0.05, gt=0.0, le=0.5, doc="z_E axis to each finger's inner face")
    finger_thickness: float = param(0.01, gt=0.0, le=0.1, doc="along y_E, m")
    finger_width: float = param(0.04, gt=0.0, le=0.2, doc="along x_E, m")


@dataclass(frozen=True, kw_only=True)
class ChaserConfig:
    base: BaseConfig = param()
    arm: ArmConfig = param()
    initial: InitialState = param()
    thrusters: ThrustersConfig = param()
    gripper: GripperConfig = param(GripperConfig())

    def validate(self, prefix: str) -> None:
        last = float(np.linalg.norm(self.arm.links[-1].b))
        if self.gripper.palm_offset >= last:
            raise ScenarioError(
                f"{prefix}.gripper.palm_offset: expected a value < {last:g} (link 6's b), "
                f"got {self.gripper.palm_offset}"
            )


@dataclass(frozen=True, kw_only=True)
class SupportConfig:
    apex: Vec3 = param(shape=(3,), doc="Q3, target body frame")
    upper_vertex: Vec3 = param(shape=(3,), doc="Q1, target body frame")
    lower_vertex: Vec3 = param(shape=(3,), doc="Q2, target body frame")
    bar_width: float = param(0.04, gt=0.0, le=0.2)
    bar_thickness: float = param(0.03, gt=0.0, le=0.2)


@dataclass(frozen=True, kw_only=True)
class PanelConfig:
    length: float = param(2.0, gt=0.0, doc="extent along the target's +y from its root")
    height: float = param(1.0, gt=0.0, doc="extent along the target's z")
    thickness: float = param(0.025, gt=0.0)
    gap: float = param(0.02, ge=0.0, doc="clearance between the support's bar and the panel")


@dataclass(frozen=True, kw_only=True)
class ThreeAxisConfig:
    attitude_deg: Vec3 = param(shape=(3,), doc="Ψ_td, Z-Y-X in Σ_O2 (Eq. 47)")
    natural_frequency_rad_s: float = param(0.05, gt=0.0, le=10.0)
    damping_ratio: float = param(1.0, gt=0.0, le=5.0)
    max_torque: float = param(1.0, gt=0.0, doc="per axis, N·m")


@dataclass(frozen=True, kw_only=True)
class SpinConfig:
    axis: Vec3 = param((1.0, 0.0, 0.0), shape=(3,), doc="spin axis in the target body frame")
    rate_deg_s: float = param(2.0, ge=-360.0, le=360.0)
    gain: float = param(0.2, gt=0.0, le=10.0, doc="rate-loop bandwidth, rad/s")
    max_torque: float = param(1.0, gt=0.0)

    def validate(self, prefix: str) -> None:
        if float(np.linalg.norm(self.axis)) < 1e-9:
            raise ScenarioError(f"{prefix}.axis: expected a non-zero vector, got {list(self.axis)}")


@dataclass(frozen=True, kw_only=True)
class TargetConfig:
    mode: TargetMode = param()
    mass: float = param(gt=0.0)
    moments: Vec3 = param(shape=(3,), gt=0.0)
    products: Vec3 = param((0.0, 0.0, 0.0), shape=(3,))
    body_size: Vec3 = param((1.0, 1.0, 1.0), shape=(3,), gt=0.0)
    control_rate_hz: float = param(10.0, gt=0.0, le=5000.0)
    initial: InitialState = param()
    three_axis: ThreeAxisConfig = param()
    spin: SpinConfig = param(SpinConfig())
    support: SupportConfig = param()
    panel: PanelConfig = param(PanelConfig())

    def validate(self, prefix: str) -> None:
        _check_inertia(f"{prefix}.moments", self.moments, self.products)


@dataclass(frozen=True, kw_only=True)
class CameraMount:
    parent: MountFrame = param()
    position: Vec3 = param(shape=(3,), doc="optical centre in the parent frame, m")
    attitude_deg: Vec3 = param(
        shape=(3,), doc="Z-Y-X Euler angles of the optical frame (x right, y down, z forward)"
    )


@dataclass(frozen=True, kw_only=True)
class CamerasConfig:
    width_px: int = param(512, ge=16, le=8192)
    height_px: int = param(512, ge=16, le=8192)
    fov_deg: float = param(36.0, gt=1.0, lt=170.0, doc="horizontal field of view")
    distortion: Vec3 = param(
        (0.0, 0.0, 0.0, 0.0, 0.0),
        shape=(5,),
        ge=-1.0,
        le=1.0,
        doc="lens distortion k1, k2, p1, p2, k3 (OpenCV's model), all four cameras; 0 = none",
    )
    base_left: CameraMount = param()
    base_right: CameraMount = param()
    ee_left: CameraMount = param()
    ee_right: CameraMount = param()

    @property
    def distorted(self) -> bool:
        """Whether the lens has any distortion (every distortion step is skipped if not)."""
        return any(k != 0.0 for k in self.distortion)


@dataclass(frozen=True, kw_only=True)
class OutageConfig:
    """A stretch of image times during which the support is out of the cameras' view."""

    start_s: float = param(ge=0.0)
    end_s: float = param(gt=0.0)

    def validate(self, prefix: str) -> None:
        if self.end_s <= self.start_s:
            raise ScenarioError(
                f"{prefix}.end_s: expected more than start_s ({self.start_s}), got {self.end_s}"
            )


@dataclass(frozen=True, kw_only=True)
class VisionConfig:
    rate_hz: float = param(4.0, gt=0.0, le=200.0)
    latency_s: float = param(0.5, ge=0.0, le=10.0, doc="image time to result (Section 6.2.2)")
    outages: tuple[OutageConfig, ...] = param((), doc="closed loop: support out of view")
    # The operator's reference points (Section 4.2.4) in pixels of the first frame; when
    # absent they are derived from the first frame's truth (the operator's click).
    pr1_left: Vec3 | None = param(None, shape=(2,), doc="inside the triangle, left image")
    pr2_left: Vec3 | None = param(None, shape=(2,), doc="on the panel, left image")
    pr1_right: Vec3 | None = param(None, shape=(2,), doc="inside the triangle, right image")
    pr2_right: Vec3 | None = param(None, shape=(2,), doc="on the panel, right image")


@dataclass(frozen=True, kw_only=True)
class NoiseConfig:
    """Image noise: Eqs. 16–17's additive Gaussian plus dark current and read noise."""

    mean: float = param(20.0, ge=0.0, le=255.0, doc="grey levels (Eq. 17)")
    variance: float = param(400.0, ge=0.0, le=65025.0, doc="grey levels² (Eq. 17)")
    dark_current_dn_s: float = param(0.0, ge=0.0, le=1e5, doc="mean dark signal rate, DN/s")
    integration_time_s: float = param(0.01, gt=0.0, le=10.0, doc="exposure time")
    read_noise_dn: float = param(0.0, ge=0.0, le=255.0, doc="σ of the read-out noise, DN")


@dataclass(frozen=True, kw_only=True)
class AlbedoConfig:
    bus: float = param(0.45, ge=0.0, le=1.0, doc="gold-foil multilayer insulation")
    panel: float = param(0.10, ge=0.0, le=1.0, doc="solar cells")
    panel_grid: float = param(0.55, ge=0.0, le=1.0, doc="metal grid between the cells")
    support: float = param(0.85, ge=0.0, le=1.0, doc="white-painted booms")
    arm: float = param(0.75, ge=0.0, le=1.0)
    base: float = param(0.55, ge=0.0, le=1.0)
    board_white: float = param(0.90, ge=0.0, le=1.0, doc="calibration board")
    board_marker: float = param(0.04, ge=0.0, le=1.0, doc="calibration markers")


@dataclass(frozen=True, kw_only=True)
class RenderConfig:
    """Illumination and rendering (docs/rendering.md)."""

    sun_direction: Vec3 = param((-0.6, 0.35, -0.72), shape=(3,), doc="towards the Sun, Σ_O2")
    sun_irradiance: float = param(1.3, ge=0.0, le=100.0, doc="relative units")
    ambient: float = param(0.03, ge=0.0, le=10.0, doc="diffuse fill (Earthshine), relative")
    exposure: float = param(1.0, gt=0.0, le=100.0, doc="grey levels per unit radiance / 255")
    msaa_samples: int = param(4, ge=0, le=16, doc="multisample anti-aliasing of edges")
    panel_cell: float = param(0.10, gt=0.0, le=1.0, doc="solar-cell pitch, m")
    panel_gap: float = param(0.008, ge=0.0, le=0.1, doc="grid line width, m")
    stars: int = param(400, ge=0, le=100000, doc="stars on the sky")
    star_brightness: float = param(120.0, ge=0.0, le=255.0, doc="grey level of the brightest")
    earth: bool = param(False, doc="draw the Earth (nadir, +z of Σ_O2) in the background")
    earth_albedo: float = param(0.3, ge=0.0, le=1.0)
    near: float = param(0.05, gt=0.0, doc="near clipping distance, m")
    far: float = param(500.0, gt=0.0, doc="far clipping distance, m")
    albedo: AlbedoConfig = param(AlbedoConfig())

    def validate(self, prefix: str) -> None:
        if float(np.linalg.norm(self.sun_direction)) < 1e-9:
            raise ScenarioError(
                f"{prefix}.sun_direction: expected a non-zero vector, "
                f"got {list(self.sun_direction)}"
            )
        if self.far <= self.near:
            raise ScenarioError(
                f"{prefix}.far: expected a value > near ({self.near}), got {self.far}"
            )


@dataclass(frozen=True, kw_only=True)
class CalibrationConfig:
    """The emulated calibration of the base stereo pair (Section 4.2.5)."""

    rows: int = param(7, ge=3, le=30, doc="markers per column of the array")
    cols: int = param(7, ge=3, le=30, doc="markers per row of the array")
    spacing: float = param(0.06, gt=0.0, le=1.0, doc="marker pitch, m")
    diameter: float = param(0.03, gt=0.0, le=1.0, doc="marker diameter, m")
    margin: float = param(0.04, ge=0.0, le=1.0, doc="white border around the array, m")
    views: int = param(24, ge=3, le=500, doc="board poses")
    min_distance: float = param(1.0, gt=0.0, doc="closest board distance from Σ_R1, m")
    max_distance: float = param(2.5, gt=0.0, doc="farthest board distance, m")
    max_tilt_deg: float = param(35.0, ge=0.0, le=80.0, doc="board tilt from facing the rig")
    noisy: bool = param(True, doc="add the camera noise model to the calibration images")

    def validate(self, prefix: str) -> None:
        if self.max_distance < self.min_distance:
            raise ScenarioError(
                f"{prefix}.max_distance: expected a value >= min_distance ({self.min_distance}),"
                f" got {self.max_distance}"
            )
        if self.diameter >= self.spacing:
            raise ScenarioError(
                f"{prefix}.diameter: expected a value < spacing ({self.spacing}), "
                f"got {self.diameter}"
            )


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
        1.0, gt=0.0, le=90.0, doc="largest rate of the reach's end joints following estimates"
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
    settle_timeout_s: float = param(
        20.0, gt=0.0, le=600.0, doc="time after the approach to meet the tolerances"
    )


@dataclass(frozen=True, kw_only=True)
class CaptureConfig:
    position_threshold: float = param(0.05, gt=0.0, doc="m (Section 6.2.2)")
    attitude_threshold_deg: float = param(3.0, gt=0.0, le=180.0)
    ee_in_cap_position: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="Σ_E in Σ_Cap at the grasp")
    ee_in_cap_attitude_deg: Vec3 = param(
        (0.0, 0.0, -90.0), shape=(3,), doc="Σ_E in Σ_Cap at the grasp (tool along o_Cap)"
    )
    planner: PlannerKind = param(
        PlannerKind.CPC, doc="cpc, separated or free_floating (Section 5.3; docs/capture.md)"
    )
    arm: CaptureArmConfig = param(CaptureArmConfig())
    grasp: GraspConfig = param(GraspConfig())


@dataclass(frozen=True, kw_only=True)
class GyroConfig:
    """Rate gyro of the base: white noise and a random-walk bias, per axis."""

    noise_density_deg_sqrt_s: float = param(0.001, ge=0.0, doc="angle random walk")
    bias_initial_deg_s: float = param(0.005, ge=0.0, doc="1σ of the initial bias")
    bias_walk_deg_s_sqrt_s: float = param(1e-5, ge=0.0, doc="rate random walk of the bias")


@dataclass(frozen=True, kw_only=True)
class NavigationConfig:
    """The relative-navigation Kalman filter (docs/closed-loop.md)."""

    gyro: GyroConfig = param(GyroConfig())
    latency_compensation: bool = param(True, doc="fuse at the image time, re-propagate")
    reference_range_m: float = param(4.6, gt=0.0, doc="range of the vision noise figures")
    position_std_m: Vec3 = param(shape=(3,), gt=0.0, doc="vision 1σ in Σ_R1 at that range")
    attitude_std_deg: Vec3 = param(shape=(3,), gt=0.0, doc="vision 1σ in Σ_R2 at that range")
    min_std_scale: float = param(0.2, gt=0.0, le=1.0, doc="floor of the range scaling")
    acceleration_noise: float = param(2e-4, ge=0.0, doc="relative acceleration, m/s²/√Hz")
    target_rate_noise: float = param(3e-4, ge=0.0, doc="target angular rate, rad/s²/√Hz")
    initial_velocity_std: float = param(0.05, gt=0.0, doc="m/s")
    initial_rate_std_deg_s: float = param(1.0, gt=0.0)
    gate_probability: float = param(0.9999, gt=0.5, lt=1.0, doc="χ² gate of the innovations")
    max_rejections: int = param(8, ge=1, doc="consecutive rejections before a re-initialisation")
    converged_attitude_std_deg: float = param(
        0.4, gt=0.0, doc="the approach starts once the attitude 1σ is below this"
    )
    converged_velocity_std: float = param(0.002, gt=0.0, doc="… and the velocity 1σ, m/s")


@dataclass(frozen=True, kw_only=True)
class ClosedLoopConfig:
    duration_s: float = param(gt=0.0, le=3600.0, doc="length of the closed-loop run")
    render_workers: int = param(0, ge=0, le=64, doc="rendering processes (0: one per core)")


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A whole mission scenario; ``pipelines/paper2010.toml`` is the paper's."""

    scenario: ScenarioMeta = param()
    orbit: OrbitConfig = param()
    simulation: SimulationConfig = param()
    chaser: ChaserConfig = param()
    target: TargetConfig = param()
    cameras: CamerasConfig = param()
    vision: VisionConfig = param(VisionConfig())
    noise: NoiseConfig = param(NoiseConfig())
    render: RenderConfig = param(RenderConfig())
    calibration: CalibrationConfig = param(CalibrationConfig())
    approach: ApproachConfig = param()
    capture: CaptureConfig = param(CaptureConfig())
    navigation: NavigationConfig = param()
    closed_loop: ClosedLoopConfig = param()

    @property
    def seed(self) -> int:
        return self.scenario.seed

    def validate(self, prefix: str) -> None:
        lim = self.capture.arm
        for i, q in enumerate(self.chaser.arm.initial_joint_angles_deg):
            if not lim.joint_min_deg[i] <= q <= lim.joint_max_deg[i]:
                raise ScenarioError(
                    f"chaser.arm.initial_joint_angles_deg: expected joint {i + 1} within "
                    f"capture.arm's limits [{lim.joint_min_deg[i]}, {lim.joint_max_deg[i]}], "
                    f"got {q}"
                )

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict of every value, defaults included (the resolved scenario)."""
        out: dict[str, Any] = to_plain(self)
        return out

    def digest(self) -> str:
        """SHA-256 of the resolved scenario's canonical JSON."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def _check_inertia(key: str, moments: Vec3, products: Vec3) -> None:
    eig = np.linalg.eigvalsh(inertia_matrix(moments, products))
    if eig.min() <= 0.0:
        raise ScenarioError(f"{key}: inertia tensor is not positive definite, got {list(moments)}")
    # The triangle inequality is not enforced: Table I's B4 (Ixx 1.2329 > Iyy + Izz) breaks
    # it, and the paper's numbers are the specification (docs/arm.md).


def inertia_matrix(moments: Vec3, products: Vec3) -> np.ndarray:
    """3×3 inertia tensor from (Ixx, Iyy, Izz) and tensor entries (Ixy, Ixz, Iyz)."""
    ixx, iyy, izz = moments
    ixy, ixz, iyz = products
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Validate a nested dict (parsed TOML, overrides applied) into a ``Scenario``."""
    return build(Scenario, data)


def apply_override(data: dict[str, Any], dotted_key: str, value: Any) -> None:
    """Set ``dotted_key`` (``a.b.c`` or ``a.links[2].mass``) in a nested dict, in place."""
    parts = dotted_key.split(".")
    if not dotted_key or any(not p for p in parts):
        raise ScenarioError(f"--set {dotted_key!r}: expected a dotted key such as orbit.model")
    node: Any = data
    for i, part in enumerate(parts):
        name, index = _split_index(dotted_key, part)
        last = i == len(parts) - 1
        if index is None:
            if last:
                node[name] = value
                return
            child = node.setdefault(name, {})
            if not isinstance(child, dict):
                raise ScenarioError(f"{'.'.join(parts[: i + 1])}: is a value, not a table")
            node = child
        else:
            seq = node.get(name)
            if not isinstance(seq, list) or not -len(seq) <= index < len(seq):
                raise ScenarioError(f"{dotted_key}: no entry [{index}] in {name}")
            if last:
                seq[index] = value
                return
            node = seq[index]


def _split_index(dotted_key: str, part: str) -> tuple[str, int | None]:
    if not part.endswith("]"):
        return part, None
    name, _, idx = part[:-1].partition("[")
    try:
        return name, int(idx)
    except ValueError:
        raise ScenarioError(f"{dotted_key}: bad index [{idx}]") from None
