"""The scenario: every physical and pipeline parameter of a mission, as typed records.

The values live in TOML files under ``pipelines/`` (``paper2010.toml`` is the paper's
case); this module only defines their shape, units and valid ranges. Units are SI unless
the key says otherwise (``_deg``, ``_deg_s``, ``_hz``, ``_km``, ``_px``).
"""

from __future__ import annotations

import datetime
import enum
import hashlib
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from capturekit.core.config.chaser import (
    ArmConfig,
    BaseConfig,
    ChaserConfig,
    EncodersConfig,
    GripperConfig,
    InitialState,
    LinkConfig,
    ThrustersConfig,
    ThrusterUnit,
    WristSensorConfig,
)
from capturekit.core.config.mission import (
    ApproachConfig,
    CaptureArmConfig,
    CaptureConfig,
    ClosedLoopConfig,
    ContactConfig,
    GraspConfig,
    GyroConfig,
    MeasurementNoise,
    NavigationConfig,
    PlannerKind,
    TargetRotationModel,
)
from capturekit.core.config.records import Vec3, build, inertia_matrix, param, set_dotted, to_plain
from capturekit.core.config.sensing import (
    Acquisition,
    AlbedoConfig,
    Antialiasing,
    CalibrationConfig,
    CameraMount,
    CamerasConfig,
    LampConfig,
    MountFrame,
    NoiseConfig,
    NoiseGenerator,
    OutageConfig,
    RenderConfig,
    VisionConfig,
)
from capturekit.core.config.target import (
    PanelConfig,
    SpinConfig,
    SupportConfig,
    TargetConfig,
    TargetMode,
    ThreeAxisConfig,
)
from capturekit.errors import ScenarioError

__all__ = [
    "Acquisition",
    "AlbedoConfig",
    "Antialiasing",
    "ApproachConfig",
    "ArmConfig",
    "BaseConfig",
    "CalibrationConfig",
    "CameraMount",
    "CamerasConfig",
    "CaptureArmConfig",
    "CaptureConfig",
    "ChaserConfig",
    "ClosedLoopConfig",
    "ContactConfig",
    "EncodersConfig",
    "GraspConfig",
    "GripperConfig",
    "GyroConfig",
    "InitialState",
    "LampConfig",
    "LinkConfig",
    "MeasurementNoise",
    "MountFrame",
    "NavigationConfig",
    "NoiseConfig",
    "NoiseGenerator",
    "OrbitConfig",
    "OrbitModel",
    "OutageConfig",
    "PanelConfig",
    "PlannerKind",
    "RenderConfig",
    "Scenario",
    "ScenarioMeta",
    "SimulationConfig",
    "SpinConfig",
    "SupportConfig",
    "TargetConfig",
    "TargetMode",
    "TargetRotationModel",
    "ThreeAxisConfig",
    "ThrusterUnit",
    "ThrustersConfig",
    "Vec3",
    "VisionConfig",
    "WristSensorConfig",
    "apply_override",
    "inertia_matrix",
    "scenario_from_dict",
]


DEFAULT_EPOCH_UTC = "2010-01-01T00:00:00Z"
"""Mission time 0 unless a scenario says otherwise: a fixed date, so that the same scenario
gives the same stamps (the paper's year; nothing depends on the orbit's phase)."""


def epoch_ns_from_iso(text: str, key: str) -> int:
    """Nanoseconds since the Unix epoch of an ISO 8601 UTC date-time (``Z`` or ``+00:00``);
    ScenarioError naming ``key`` for anything else."""
    try:
        when = datetime.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise ScenarioError(f"{key}: expected an ISO 8601 UTC date-time, got {text!r}") from None
    if when.utcoffset() != datetime.timedelta(0):
        raise ScenarioError(f"{key}: expected a UTC date-time (Z or +00:00), got {text!r}")
    if when.year < 1970:
        raise ScenarioError(f"{key}: expected a date-time from 1970 on, got {text!r}")
    delta = when - datetime.datetime(1970, 1, 1, tzinfo=datetime.timezone.utc)
    return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1_000


class OrbitModel(enum.Enum):
    """Relative orbital dynamics applied to the chaser."""

    CW = "cw"  # Clohessy–Wiltshire (Hill) forces in the target's orbital frame
    NONE = "none"  # free space: no orbital forces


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
    epoch_utc: str = param(
        DEFAULT_EPOCH_UTC,
        doc="UTC date and time of mission time 0 (ISO 8601, e.g. 2010-01-01T00:00:00Z): "
        "bag stamps are the epoch plus mission time",
    )

    def validate(self, prefix: str) -> None:
        key = f"{prefix}.epoch_utc" if prefix else "epoch_utc"
        epoch_ns_from_iso(self.epoch_utc, key)

    @property
    def epoch_ns(self) -> int:
        """The epoch in nanoseconds since 1970-01-01T00:00:00Z (the ROS time base)."""
        return epoch_ns_from_iso(self.epoch_utc, "simulation.epoch_utc")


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


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Validate a nested dict (parsed TOML, overrides applied) into a ``Scenario``."""
    return build(Scenario, data)


def apply_override(data: dict[str, Any], dotted_key: str, value: Any) -> None:
    """Set ``dotted_key`` (``a.b.c`` or ``a.links[2].mass``) in a nested dict, in place."""
    if not dotted_key or any(not p for p in dotted_key.split(".")):
        raise ScenarioError(f"--set {dotted_key!r}: expected a dotted key such as orbit.model")
    set_dotted(data, dotted_key, value)
