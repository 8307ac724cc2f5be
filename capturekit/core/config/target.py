"""The target's records: its panel support, attitude modes and mass properties."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from capturekit.core.config.chaser import InitialState
from capturekit.core.config.records import Vec3, check_inertia, param
from capturekit.errors import ScenarioError


class TargetMode(enum.Enum):
    """How the target's attitude controller behaves (Section 6.1, Target Controller)."""

    THREE_AXIS = "three_axis"
    SPIN = "spin"
    TUMBLING = "tumbling"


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
        check_inertia(f"{prefix}.moments", self.moments, self.products)
