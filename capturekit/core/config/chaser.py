"""The chaser's records: base, arm links, thrusters, gripper and initial state (Table I)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capturekit.core.config.records import Vec3, check_inertia, param
from capturekit.errors import ScenarioError


@dataclass(frozen=True, kw_only=True)
class BaseConfig:
    mass: float = param(gt=0.0)
    moments: Vec3 = param(shape=(3,), gt=0.0, doc="Ixx Iyy Izz about the CM, kg·m²")
    products: Vec3 = param(shape=(3,), doc="Ixy Ixz Iyz, tensor entries, kg·m²")
    size: Vec3 = param(shape=(3,), gt=0.0, doc="box extents along x, y, z")
    joint1_offset: Vec3 = param(shape=(3,), doc="b_0: base CM to joint 1, base frame")
    r1_offset: Vec3 = param(shape=(3,), doc="base CM to the origin of Σ_R1 (Eq. 44)")

    def validate(self, prefix: str) -> None:
        check_inertia(f"{prefix}.moments", self.moments, self.products)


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
        check_inertia(f"{prefix}.moments", self.moments, self.products)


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
class EncodersConfig:
    """The arm's joint encoders (docs/capture.md): absolute angle encoders and rate sensors."""

    counts_per_revolution: int = param(
        1_048_576, ge=0, doc="angle quantisation (20 bit); 0: ideal angles"
    )
    rate_noise_deg_s: float = param(0.01, ge=0.0, le=10.0, doc="1σ white noise of the rates")


@dataclass(frozen=True, kw_only=True)
class WristSensorConfig:
    """Six-axis force/torque sensor at the wrist (link 6's frame), read at the control rate."""

    force_noise_n: float = param(0.05, ge=0.0, le=100.0, doc="1σ white noise per axis, N")
    torque_noise_nm: float = param(0.005, ge=0.0, le=10.0, doc="1σ white noise per axis, N·m")


@dataclass(frozen=True, kw_only=True)
class ChaserConfig:
    base: BaseConfig = param()
    arm: ArmConfig = param()
    initial: InitialState = param()
    thrusters: ThrustersConfig = param()
    gripper: GripperConfig = param(GripperConfig())
    encoders: EncodersConfig = param(EncodersConfig())
    wrist_sensor: WristSensorConfig = param(WristSensorConfig())

    def validate(self, prefix: str) -> None:
        last = float(np.linalg.norm(self.arm.links[-1].b))
        if self.gripper.palm_offset >= last:
            raise ScenarioError(
                f"{prefix}.gripper.palm_offset: expected a value < {last:g} (link 6's b), "
                f"got {self.gripper.palm_offset}"
            )
