"""The built-in target feature kinds (Section 3.1, Fig. 2) and their placement on the bus.

- ``triangular_support`` — the paper's solar-panel support (its geometry stays in
  ``core.spatial.geometry`` and ``core.spatial.mesh``; Σ_Cap by Eqs. 18–31);
- ``paf_ring`` — the payload attach fitting's ring: a lip ``lip_width`` wide (radially) and
  ``lip_height`` proud of its face, outer diameter ``diameter`` (1194 mm, 937 mm …);
- ``nozzle`` — the apogee motor's cone: a conical shell from the throat at the bus to the
  exit ``length`` out along +z_F;
- ``boom`` — a cylinder ``diameter`` thick (≤ 30 mm in Section 3.1) from Σ_F's origin
  ``length`` along +z_F;
- ``body_contour`` — the bus box itself (its vertices; no geometry of its own).

Each kind's geometry is in its own frame Σ_F (z along the ring's or cone's axis, the boom's
length); ``feature_solids``, ``feature_meshes`` and ``feature_frames`` place it on the bus.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.config.features import FeatureConfig
from capturekit.core.config.records import param
from capturekit.core.config.target import TRIANGULAR_SUPPORT, SupportConfig, TargetConfig
from capturekit.core.spatial.frames import (
    FloatArray,
    invert_transform,
    rotation_from_euler_zyx_deg,
    transform,
)
from capturekit.core.spatial.geometry import Solid, SolidKind
from capturekit.core.spatial.mesh import Mesh
from capturekit.core.spatial.shapes import frustum_shell_mesh, rod_mesh, tube_mesh
from capturekit.core.target.kinds import FeatureKind, feature_kind, register_kind
from capturekit.core.target.support import frames_from_corner_points, support_corner_points
from capturekit.errors import DegenerateGeometryError, ScenarioError


def _frame(x: ArrayLike, y: ArrayLike, z: ArrayLike, origin: ArrayLike) -> FloatArray:
    """The frame with axes x, y, z (columns) at ``origin``."""
    return transform(np.column_stack([x, y, z]), origin)


# ---- the triangular support ------------------------------------------------------------


class TriangularSupport(FeatureKind):
    """The paper's support: Q1–Q3 (``apex``, ``upper_vertex``, ``lower_vertex``) in Σ_F."""

    name = TRIANGULAR_SUPPORT
    dimensions = SupportConfig
    material = "support"
    graspable = True
    capture_override = False  # Σ_Cap is Eqs. 22–31 of its corners

    def _frames(self, dims: SupportConfig) -> FloatArray:
        Q = np.array([dims.upper_vertex, dims.lower_vertex, dims.apex], dtype=float)
        return frames_from_corner_points(support_corner_points(Q, dims.bar_width)).T_points_from_cap

    def validate(self, feature: FeatureConfig, key: str) -> None:
        try:
            self._frames(feature.dimensions)
        except (DegenerateGeometryError, FloatingPointError):
            d = feature.dimensions
            raise ScenarioError(
                f"{key}.dimensions: the support triangle is degenerate, got "
                f"{[list(d.upper_vertex), list(d.lower_vertex), list(d.apex)]}"
            ) from None

    def capture_frame(self, feature: FeatureConfig) -> FloatArray:
        return self._frames(feature.dimensions)


# ---- the PAF ring ----------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class RingDimensions:
    diameter: float = param(1.194, gt=0.05, le=6.0, doc="the lip's outer diameter, m")
    lip_width: float = param(0.04, gt=0.0, doc="radial width of the lip, m")
    lip_height: float = param(0.06, gt=0.0, le=1.0, doc="how far the lip stands proud, m")
    segments: int = param(256, ge=16, le=4096, doc="facets per turn of the drawn ring")
    collision_segments: int = param(48, ge=8, le=512, doc="boxes of its collision shape")

    @property
    def outer_radius(self) -> float:
        return 0.5 * self.diameter

    @property
    def inner_radius(self) -> float:
        return 0.5 * self.diameter - self.lip_width


class PafRing(FeatureKind):
    """A launch adapter ring: the lip from z = 0 (its face) to z = ``lip_height``; the
    default Σ_Cap sits on the lip at +x_F, mid-height, n along the lip (+y_F), o along −z_F
    (the gripper comes along the ring's axis), a = n × o."""

    name = "paf_ring"
    dimensions = RingDimensions
    material = "support"
    graspable = True

    def validate(self, feature: FeatureConfig, key: str) -> None:
        d: RingDimensions = feature.dimensions
        if d.lip_width >= d.outer_radius:
            raise ScenarioError(
                f"{key}.dimensions.lip_width: expected less than the ring's radius "
                f"{d.outer_radius:g}, got {d.lip_width}"
            )

    def extent_m(self, feature: FeatureConfig) -> float:
        return float(feature.dimensions.outer_radius)

    def mesh(self, feature: FeatureConfig, material: int) -> Mesh:
        d: RingDimensions = feature.dimensions
        return tube_mesh(d.outer_radius, d.inner_radius, 0.0, d.lip_height, material, d.segments)

    def solids(self, feature: FeatureConfig) -> list[Solid]:
        d: RingDimensions = feature.dimensions
        n = d.collision_segments
        r_mid = d.outer_radius - 0.5 * d.lip_width
        size = np.array([d.lip_width, 2.0 * d.outer_radius * np.tan(np.pi / n), d.lip_height])
        out = []
        for j in range(n):
            phi = 2.0 * np.pi * j / n
            radial = np.array([np.cos(phi), np.sin(phi), 0.0])
            tangent = np.array([-np.sin(phi), np.cos(phi), 0.0])
            centre = r_mid * radial + [0.0, 0.0, 0.5 * d.lip_height]
            T = _frame(radial, tangent, (0.0, 0.0, 1.0), centre)
            out.append(Solid(f"lip_{j}", SolidKind.BOX, T, size, feature.surface))
        return out

    def capture_frame(self, feature: FeatureConfig) -> FloatArray:
        d: RingDimensions = feature.dimensions
        r_mid = d.outer_radius - 0.5 * d.lip_width
        return _frame((0, 1, 0), (0, 0, -1), (-1, 0, 0), (r_mid, 0.0, 0.5 * d.lip_height))


# ---- the apogee motor's nozzle ---------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class NozzleDimensions:
    throat_radius: float = param(0.06, gt=0.0, le=1.0, doc="inner radius at the bus, m")
    exit_radius: float = param(0.35, gt=0.0, le=2.0, doc="inner radius at the exit, m")
    length: float = param(0.55, gt=0.0, le=3.0, doc="from the throat to the exit plane, m")
    wall_thickness: float = param(0.008, gt=0.0, le=0.1, doc="along the radius, m")
    segments: int = param(128, ge=16, le=4096)
    collision_segments: int = param(32, ge=8, le=512)


class Nozzle(FeatureKind):
    """A divergent cone along +z_F, throat at z = 0; the default Σ_Cap is the throat's
    centre, o along −z_F (the probe goes in along the axis), n = +x_F, a = n × o."""

    name = "nozzle"
    dimensions = NozzleDimensions
    material = "bus"
    graspable = True

    def validate(self, feature: FeatureConfig, key: str) -> None:
        d: NozzleDimensions = feature.dimensions
        if d.exit_radius <= d.throat_radius:
            raise ScenarioError(
                f"{key}.dimensions.exit_radius: expected more than the throat radius "
                f"{d.throat_radius:g} (a divergent cone), got {d.exit_radius}"
            )

    def extent_m(self, feature: FeatureConfig) -> float:
        d: NozzleDimensions = feature.dimensions
        return float(d.exit_radius + d.wall_thickness)

    def mesh(self, feature: FeatureConfig, material: int) -> Mesh:
        d: NozzleDimensions = feature.dimensions
        return frustum_shell_mesh(
            d.throat_radius, d.exit_radius, d.length, d.wall_thickness, material, d.segments
        )

    def solids(self, feature: FeatureConfig) -> list[Solid]:
        """Staves along the cone's wall, wide enough to close it at the exit."""
        d: NozzleDimensions = feature.dimensions
        n, t = d.collision_segments, d.wall_thickness
        dr = d.exit_radius - d.throat_radius
        slant = float(np.hypot(dr, d.length))
        r_c = 0.5 * (d.throat_radius + d.exit_radius) + 0.5 * t
        size = np.array([t, 2.0 * (d.exit_radius + t) * np.tan(np.pi / n), slant])
        out = []
        for j in range(n):
            phi = 2.0 * np.pi * j / n
            radial = np.array([np.cos(phi), np.sin(phi), 0.0])
            along = (dr * radial + [0.0, 0.0, d.length]) / slant
            normal = (d.length * radial - [0.0, 0.0, dr]) / slant
            centre = r_c * radial + [0.0, 0.0, 0.5 * d.length]
            T = _frame(normal, np.cross(along, normal), along, centre)
            out.append(Solid(f"stave_{j}", SolidKind.BOX, T, size, feature.surface))
        return out

    def capture_frame(self, feature: FeatureConfig) -> FloatArray:
        return _frame((1, 0, 0), (0, 0, -1), (0, 1, 0), (0.0, 0.0, 0.0))


# ---- a cylindrical boom ----------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class BoomDimensions:
    diameter: float = param(0.03, gt=0.0, le=0.5, doc="m (Section 3.1: not above 30 mm)")
    length: float = param(1.0, gt=0.0, le=20.0, doc="from Σ_F's origin along +z_F, m")
    segments: int = param(32, ge=8, le=1024)


class Boom(FeatureKind):
    """A rod along +z_F; the default Σ_Cap is at mid-length on its axis, n along it (+z_F),
    o along −x_F (the gripper comes from +x_F), a = n × o."""

    name = "boom"
    dimensions = BoomDimensions
    material = "support"
    graspable = True

    def extent_m(self, feature: FeatureConfig) -> float:
        return 0.5 * float(feature.dimensions.diameter)

    def mesh(self, feature: FeatureConfig, material: int) -> Mesh:
        d: BoomDimensions = feature.dimensions
        return rod_mesh(0.5 * d.diameter, d.length, material, d.segments)

    def solids(self, feature: FeatureConfig) -> list[Solid]:
        d: BoomDimensions = feature.dimensions
        r = 0.5 * d.diameter
        T = transform(np.eye(3), (0.0, 0.0, 0.5 * d.length))
        size = np.array([r, r, d.length])
        return [Solid("rod", SolidKind.CYLINDER, T, size, feature.surface)]

    def capture_frame(self, feature: FeatureConfig) -> FloatArray:
        d: BoomDimensions = feature.dimensions
        return _frame((0, 0, 1), (-1, 0, 0), (0, -1, 0), (0.0, 0.0, 0.5 * d.length))


# ---- the bus's contour -----------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class ContourDimensions:
    """No dimensions of its own: the bus box is ``target.body_size``."""


class BodyContour(FeatureKind):
    """The bus box (Section 4: the far-range backup): its eight vertices, Σ_F the body
    frame; nothing to draw or collide beyond the bus, nothing to grasp."""

    name = "body_contour"
    dimensions = ContourDimensions
    material = "bus"
    capture_override = False

    def validate(self, feature: FeatureConfig, key: str) -> None:
        if not feature.identity_placement:
            raise ScenarioError(
                f'{key}: the body contour is the bus itself: expected face = "body" and no '
                f"position or attitude, got face {feature.face.value!r}, position "
                f"{list(feature.position)}, attitude_deg {list(feature.attitude_deg)}"
            )


for _kind in (TriangularSupport, PafRing, Nozzle, Boom, BodyContour):
    register_kind(_kind)


# ---- placement on the bus --------------------------------------------------------------


@dataclass(frozen=True)
class FeatureFrames:
    """A feature's frame Σ_F and its capture frame Σ_Cap (None: nothing to grasp) in the
    target body frame."""

    T_body_from_feature: FloatArray
    T_body_from_cap: FloatArray | None


def capture_in_feature(feature: FeatureConfig) -> FloatArray | None:
    """``T_feature_from_cap``: the entry's ``capture`` table, else its kind's default."""
    if feature.capture is not None:
        c = feature.capture
        return transform(rotation_from_euler_zyx_deg(c.attitude_deg).as_matrix(), c.position)
    return feature_kind(feature.kind).capture_frame(feature)


def feature_frames(target: TargetConfig, feature: FeatureConfig) -> FeatureFrames:
    """Σ_F and Σ_Cap of one of ``target``'s features, target body frame."""
    T = feature.T_body_from_feature(target.body_size)
    T_local = capture_in_feature(feature)
    return FeatureFrames(T, None if T_local is None else T @ T_local)


def feature_named(target: TargetConfig, name: str) -> FeatureConfig:
    for f in target.features:
        if f.name == name:
            return f
    names = [f.name for f in target.features]
    raise ScenarioError(f"feature {name!r}: the target has no such feature (it has {names})")


def feature_solids(target: TargetConfig) -> list[Solid]:
    """Every feature's collision solids but the triangular support's (its bars are
    ``target_solids``'), in the target body frame, named ``{feature}_{solid}``."""
    out = []
    for f in target.features:
        if f.kind == TRIANGULAR_SUPPORT:
            continue
        T = f.T_body_from_feature(target.body_size)
        for s in feature_kind(f.kind).solids(f):
            name = f"{f.name}_{s.name}"
            T_solid = T @ s.T_body_from_solid
            out.append(Solid(name, s.kind, T_solid, s.size, s.material, feature=f.name))
    return out


def feature_meshes(target: TargetConfig, material_ids: Mapping[str, int]) -> list[Mesh]:
    """Every feature's own mesh but the triangular support's, in the target body frame."""
    out = []
    for f in target.features:
        if f.kind == TRIANGULAR_SUPPORT:
            continue
        mesh = feature_kind(f.kind).mesh(f, material_ids[f.surface])
        if mesh is not None:
            out.append(mesh.transformed(f.T_body_from_feature(target.body_size)))
    return out


def contour_vertices(target: TargetConfig) -> FloatArray:
    """(8, 3) vertices of the bus box, target body frame (x varies slowest)."""
    h = 0.5 * np.asarray(target.body_size, float)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return signs * h


def T_feature_from_body(target: TargetConfig, feature: FeatureConfig) -> FloatArray:
    """The target body frame in Σ_F."""
    return invert_transform(feature.T_body_from_feature(target.body_size))


__all__ = [
    "BodyContour",
    "Boom",
    "BoomDimensions",
    "ContourDimensions",
    "FeatureFrames",
    "Nozzle",
    "NozzleDimensions",
    "PafRing",
    "RingDimensions",
    "T_feature_from_body",
    "TriangularSupport",
    "capture_in_feature",
    "contour_vertices",
    "feature_frames",
    "feature_meshes",
    "feature_named",
    "feature_solids",
]
