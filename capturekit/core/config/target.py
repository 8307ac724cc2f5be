"""The target's records: its features (the panel support among them), attitude modes and
mass properties."""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np

from capturekit.core.config.chaser import InitialState
from capturekit.core.config.features import Face, FeatureConfig, FeatureMaterial
from capturekit.core.config.records import Vec3, build, check_inertia, param
from capturekit.errors import ScenarioError

TRIANGULAR_SUPPORT = "triangular_support"
"""The paper's feature: the kind that defines Σ_R2 and the capture (Eqs. 18–31)."""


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
    features: tuple[FeatureConfig, ...] = param(
        (), doc="[[target.features]]: exactly one triangular_support, and any others"
    )
    panel: PanelConfig = param(PanelConfig())

    @classmethod
    def prepare_plain(cls, data: Mapping[str, Any], prefix: str) -> Mapping[str, Any]:
        """The older form: a ``[target.support]`` table is the triangular support, the
        first entry of ``features`` (its errors keep naming ``target.support``)."""
        if "support" not in data:
            return data
        key = f"{prefix}.support" if prefix else "support"
        build(SupportConfig, data["support"], key)
        features = data.get("features", [])
        if isinstance(features, list | tuple):
            for i, entry in enumerate(features):
                if isinstance(entry, Mapping) and entry.get("kind") == TRIANGULAR_SUPPORT:
                    raise ScenarioError(
                        f"{key}: the triangular support is also {prefix}.features[{i}]; "
                        f"give it once, got both"
                    )
            features = [{"kind": TRIANGULAR_SUPPORT, "dimensions": data["support"]}, *features]
        out = {k: v for k, v in data.items() if k != "support"}
        out["features"] = features
        return out

    def finish_plain(self, table: dict[str, Any]) -> dict[str, Any]:
        """The resolved target written back in the older form when that says it all (the
        paper's: one triangular support in the body frame), so that such a scenario keeps
        its digest; else the list."""
        if len(self.features) != 1:
            return table
        (f,) = self.features
        legacy = (
            f.kind == f.name == TRIANGULAR_SUPPORT
            and f.identity_placement
            and f.material is FeatureMaterial.SUPPORT
            and f.capture is None
        )
        if not legacy:
            return table
        out: dict[str, Any] = {}
        for k, v in table.items():  # the same key order: "support" where "features" was
            if k == "features":
                out["support"] = v[0]["dimensions"]
            else:
                out[k] = v
        return out

    def validate(self, prefix: str) -> None:
        check_inertia(f"{prefix}.moments", self.moments, self.products)
        key = f"{prefix}.features"
        triangles = [f for f in self.features if f.kind == TRIANGULAR_SUPPORT]
        if len(triangles) != 1:
            raise ScenarioError(
                f"{key}: expected exactly one {TRIANGULAR_SUPPORT} (Σ_R2 and the capture are "
                f"defined on it), got {len(triangles)}"
            )
        names = [f.name for f in self.features]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ScenarioError(f"{key}[{i}].name: expected a unique name, got {name!r}")
        self._check_faces(key)

    def _check_faces(self, key: str) -> None:
        from capturekit.core.target.kinds import feature_kind

        for i, f in enumerate(self.features):
            if f.face is Face.BODY:
                continue
            axis = "xyz".index(f.face.value[1])
            half = 0.5 * min(s for k, s in enumerate(self.body_size) if k != axis)
            extent = feature_kind(f.kind).extent_m(f)
            if extent > half:
                raise ScenarioError(
                    f"{key}[{i}]: a {f.kind} {2 * extent:g} m across does not fit on face "
                    f"{f.face.value} of the {list(self.body_size)} m bus, got {f.name!r}"
                )

    @cached_property
    def support(self) -> SupportConfig:
        """The triangular support with its vertices in the target body frame."""
        (feature,) = (f for f in self.features if f.kind == TRIANGULAR_SUPPORT)
        dims: SupportConfig = feature.dimensions
        if feature.identity_placement:
            return dims
        T = feature.T_body_from_feature(self.body_size)

        def place(p: Vec3) -> Vec3:
            return tuple(float(x) for x in T[:3, :3] @ np.asarray(p, float) + T[:3, 3])

        return replace(
            dims,
            apex=place(dims.apex),
            upper_vertex=place(dims.upper_vertex),
            lower_vertex=place(dims.lower_vertex),
        )

    def features_of_kind(self, kind: str) -> tuple[FeatureConfig, ...]:
        return tuple(f for f in self.features if f.kind == kind)
