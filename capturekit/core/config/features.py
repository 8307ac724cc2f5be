"""The target's features as typed records: one ``[[target.features]]`` entry each.

An entry names its ``kind`` (a registered ``core.target.kinds.FeatureKind``), its
placement on the bus (``face`` — the target body frame, or the centre of one face of the
bus box — then ``position`` and ``attitude_deg`` in that mount frame), its ``material``,
the kind's ``dimensions`` table and, where the kind allows, its capture frame Σ_Cap in the
feature's own frame Σ_F (``capture``; else the kind's default). docs/features.md.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from capturekit.core.config.records import Vec3, build, param
from capturekit.core.spatial.frames import FloatArray, rotation_from_euler_zyx_deg, transform
from capturekit.errors import ScenarioError


class Face(enum.Enum):
    """Where a feature's placement is given: the target body frame, or a face of the bus box.

    A face's mount frame has its origin at the face's centre, z along the outward normal,
    x along the body axis that follows the normal's cyclically (x → y → z → x) and y = z × x.
    """

    BODY = "body"
    PLUS_X = "+x"
    MINUS_X = "-x"
    PLUS_Y = "+y"
    MINUS_Y = "-y"
    PLUS_Z = "+z"
    MINUS_Z = "-z"


class FeatureMaterial(enum.Enum):
    """The surface class a feature is drawn with (its albedo: ``render.albedo``)."""

    BUS = "bus"
    PANEL = "panel"
    SUPPORT = "support"


def T_body_from_face(face: Face, body_size_xyz: Vec3) -> FloatArray:
    """The mount frame of ``face`` in the target body frame (identity for ``body``)."""
    if face is Face.BODY:
        return np.eye(4)
    axis = "xyz".index(face.value[1])
    sign = 1.0 if face.value[0] == "+" else -1.0
    z = np.zeros(3)
    z[axis] = sign
    x = np.zeros(3)
    x[(axis + 1) % 3] = 1.0
    origin = z * 0.5 * float(body_size_xyz[axis])
    return transform(np.column_stack([x, np.cross(z, x), z]), origin)


@dataclass(frozen=True, kw_only=True)
class CaptureFrameConfig:
    position: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="origin of Σ_Cap in Σ_F, m")
    attitude_deg: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="Z-Y-X Euler angles in Σ_F")


@dataclass(frozen=True, kw_only=True)
class FeaturePlacement:
    """The keys every feature entry has besides its ``dimensions``."""

    kind: str = param(doc="a registered feature kind (core.target.kinds)")
    name: str = param("", doc="unique among the target's features; default: the kind")
    face: Face = param(Face.BODY, doc="mount frame: the body frame or a face of the bus")
    position: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="origin of Σ_F in the mount frame")
    attitude_deg: Vec3 = param((0.0, 0.0, 0.0), shape=(3,), doc="Σ_F's Z-Y-X angles, mount frame")
    material: FeatureMaterial | None = param(None, doc="default: the kind's")
    capture: CaptureFrameConfig | None = param(None, doc="Σ_Cap in Σ_F; default: the kind's")


@dataclass(frozen=True, kw_only=True)
class FeatureConfig(FeaturePlacement):
    """One feature: its placement and its kind's ``dimensions`` record."""

    dimensions: Any = param(None, doc="the kind's dimensions record")

    @property
    def surface(self) -> str:
        """The material's name ("bus", "panel", "support"; the kind's when not given)."""
        if self.material is not None:
            return self.material.value
        from capturekit.core.target.kinds import feature_kind

        return feature_kind(self.kind).material

    @property
    def identity_placement(self) -> bool:
        return self.face is Face.BODY and not any(self.position) and not any(self.attitude_deg)

    def T_body_from_feature(self, body_size_xyz: Vec3) -> FloatArray:
        """Σ_F in the target body frame."""
        T_mount = T_body_from_face(self.face, body_size_xyz)
        R = rotation_from_euler_zyx_deg(self.attitude_deg).as_matrix()
        return np.asarray(T_mount @ transform(R, self.position))

    @classmethod
    def from_plain(cls, data: Any, key: str) -> FeatureConfig:
        """Build one ``[[target.features]]`` entry: the kind first (its registry entry says
        what ``dimensions`` holds), then the placement, then the kind's own checks."""
        from capturekit.core.target.kinds import feature_kind

        if not isinstance(data, Mapping):
            raise ScenarioError(f"{key}: expected a table, got {data!r}")
        if "kind" not in data:
            raise ScenarioError(f"{key}.kind: missing required key")
        kind = feature_kind(data["kind"], f"{key}.kind")
        raw = dict(data)
        dims_raw = raw.pop("dimensions", {})
        dimensions: Any = build(kind.dimensions, dims_raw, f"{key}.dimensions")
        placement = build(FeaturePlacement, raw, key)
        values = {f.name: getattr(placement, f.name) for f in dataclasses.fields(placement)}
        values["name"] = placement.name or kind.name
        values["material"] = placement.material or FeatureMaterial(kind.material)
        if placement.capture is not None and not kind.capture_override:
            raise ScenarioError(
                f"{key}.capture: a {kind.name}'s Σ_Cap follows from its geometry; "
                f"remove this key, got {dict(data['capture'])!r}"
            )
        feature = cls(**values, dimensions=dimensions)
        kind.validate(feature, key)
        return feature
