"""Triangle meshes of the scene's solids, for the renderer.

Meshes are flat-shaded: every triangle carries its own face normal (its sign is not
meaningful: the renderer turns it towards the viewer, which for closed opaque solids is the
outward normal of the visible face), and every vertex a material id and 2-D surface
coordinates (used for the panel's cell grid and the calibration board's markers). They are
built from ``core.spatial.geometry`` so that what is drawn is what DART simulates; the
support is the exact mitred triangular frame whose corners are P1–P6.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from capturekit.core.config.scenario import ChaserConfig, TargetConfig
from capturekit.core.spatial.frames import FloatArray
from capturekit.core.spatial.geometry import (
    Solid,
    SolidKind,
    chaser_solids,
    target_corner_points,
    target_solids,
)


class Material(enum.IntEnum):
    """Surface classes with their own albedo (``render.albedo`` in the scenario)."""

    BUS = 0
    PANEL = 1
    SUPPORT = 2
    ARM = 3
    BASE = 4
    BOARD = 5  # calibration board: white with black circular markers
    EARTH = 6


_MATERIAL_OF = {
    "bus": Material.BUS,
    "panel": Material.PANEL,
    "support": Material.SUPPORT,
    "arm": Material.ARM,
    "base": Material.BASE,
}


@dataclass(frozen=True)
class Mesh:
    """Triangles in a body's frame: 3 consecutive vertices per triangle."""

    positions_xyz: np.ndarray  # (3t, 3) float32
    normals_xyz: np.ndarray  # (3t, 3) float32, the face normal at each vertex
    uv: np.ndarray  # (3t, 2) float32, surface coordinates in m
    material: np.ndarray  # (3t,) float32 material id

    @staticmethod
    def concat(meshes: list[Mesh]) -> Mesh:
        return Mesh(
            np.concatenate([m.positions_xyz for m in meshes]).astype(np.float32),
            np.concatenate([m.normals_xyz for m in meshes]).astype(np.float32),
            np.concatenate([m.uv for m in meshes]).astype(np.float32),
            np.concatenate([m.material for m in meshes]).astype(np.float32),
        )

    def transformed(self, T: FloatArray) -> Mesh:
        R, t = T[:3, :3], T[:3, 3]
        return Mesh(
            (self.positions_xyz @ R.T + t).astype(np.float32),
            (self.normals_xyz @ R.T).astype(np.float32),
            self.uv,
            self.material,
        )

    @property
    def n_triangles(self) -> int:
        return int(self.positions_xyz.shape[0] // 3)


def _from_quads(quads: list[tuple[np.ndarray, np.ndarray]], material: int) -> Mesh:
    """Quads given as (4 corners in order around the quad, 4 uv) → 2 triangles."""
    pos: list[np.ndarray] = []
    nrm: list[np.ndarray] = []
    uv: list[np.ndarray] = []
    for corners, cuv in quads:
        n = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        n = n / np.linalg.norm(n)
        for idx in ((0, 1, 2), (0, 2, 3)):
            pos.extend(corners[list(idx)])
            uv.extend(cuv[list(idx)])
            nrm.extend([n] * 3)
    k = len(pos)
    return Mesh(
        np.asarray(pos, np.float32),
        np.asarray(nrm, np.float32),
        np.asarray(uv, np.float32),
        np.full(k, material, np.float32),
    )


def box_mesh(size: np.ndarray, material: int) -> Mesh:
    """Axis-aligned box centred on the origin; uv = the face's own two in-plane coordinates."""
    h = np.asarray(size, dtype=float) / 2.0
    quads = []
    for axis in range(3):
        u_ax, v_ax = (axis + 1) % 3, (axis + 2) % 3
        for sign in (1.0, -1.0):
            c = np.zeros(3)
            c[axis] = sign * h[axis]
            corners = []
            uvs = []
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = c.copy()
                p[u_ax], p[v_ax] = du * h[u_ax], dv * h[v_ax]
                corners.append(p)
                uvs.append((p[u_ax] + h[u_ax], p[v_ax] + h[v_ax]))
            corners_a = np.asarray(corners)
            if sign < 0:
                corners_a = corners_a[::-1]
                uvs = uvs[::-1]
            quads.append((corners_a, np.asarray(uvs)))
    return _from_quads(quads, material)


def cylinder_mesh(radius: float, height: float, material: int, segments: int = 24) -> Mesh:
    """Cylinder along z, centred on the origin, flat-shaded facets and caps."""
    ang = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    ring = np.column_stack([radius * np.cos(ang), radius * np.sin(ang)])
    z0, z1 = -height / 2.0, height / 2.0
    quads = []
    for i in range(segments):
        a, b = ring[i], ring[i + 1]
        corners = np.array([[a[0], a[1], z0], [b[0], b[1], z0], [b[0], b[1], z1], [a[0], a[1], z1]])
        quads.append((corners, np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)))
    side = _from_quads(quads, material)
    caps_pos, caps_nrm = [], []
    for z, nz in ((z1, 1.0), (z0, -1.0)):
        for i in range(segments):
            a, b = ring[i], ring[i + 1]
            tri = (
                [[0, 0, z], [a[0], a[1], z], [b[0], b[1], z]]
                if nz > 0
                else [[0, 0, z], [b[0], b[1], z], [a[0], a[1], z]]
            )
            caps_pos.extend(tri)
            caps_nrm.extend([[0, 0, nz]] * 3)
    k = len(caps_pos)
    caps = Mesh(
        np.asarray(caps_pos, np.float32),
        np.asarray(caps_nrm, np.float32),
        np.zeros((k, 2), np.float32),
        np.full(k, material, np.float32),
    )
    return Mesh.concat([side, caps])


def solid_mesh(solid: Solid) -> Mesh:
    material = _MATERIAL_OF[solid.material]
    if solid.kind is SolidKind.BOX:
        mesh = box_mesh(solid.size, material)
    else:
        mesh = cylinder_mesh(float(solid.size[0]), float(solid.size[2]), material)
    return mesh.transformed(solid.T_body_from_solid)


def support_frame_mesh(target: TargetConfig) -> Mesh:
    """The support as the exact mitred triangular frame: outer triangle P1-P3-P5 minus the
    inner P2-P4-P6, extruded ± thickness/2 along its normal (side walls included)."""
    P = target_corner_points(target)
    outer, inner = P[0::2], P[1::2]
    normal = np.cross(outer[1] - outer[0], outer[2] - outer[0])
    normal /= np.linalg.norm(normal)
    half = 0.5 * target.support.bar_thickness * normal
    quads = []
    for k in range(3):
        j = (k + 1) % 3
        # Front and back faces of bar k (between vertices k and j), as quads of the ring.
        for sgn in (1.0, -1.0):
            ring = np.array([outer[k], outer[j], inner[j], inner[k]]) + sgn * half
            quads.append((ring if sgn > 0 else ring[::-1], np.zeros((4, 2))))
        # Outer and inner side walls.
        for a, b, flip in ((outer[k], outer[j], False), (inner[k], inner[j], True)):
            wall = np.array([a - half, b - half, b + half, a + half])
            quads.append((wall[::-1] if flip else wall, np.zeros((4, 2))))
    return _from_quads(quads, Material.SUPPORT)


def target_mesh(target: TargetConfig) -> Mesh:
    """Bus, panel (with uv for its cell grid), the mitred support and the other features'
    own meshes (not their collision solids), target body frame."""
    from capturekit.core.target.features import feature_meshes  # it builds on this module

    solids = target_solids(target)
    parts = [solid_mesh(s) for s in solids if s.material != "support" and not s.feature]
    parts.append(support_frame_mesh(target))
    parts.extend(feature_meshes(target, _MATERIAL_OF))
    return Mesh.concat(parts)


def chaser_meshes(chaser: ChaserConfig) -> list[Mesh]:
    """Meshes of [base, B1, …, B6], each in its body frame."""
    return [Mesh.concat([solid_mesh(s) for s in solids]) for solids in chaser_solids(chaser)]


def board_mesh(width_m: float, height_m: float) -> Mesh:
    """Calibration board in its own frame: the plane z = 0, facing −z (towards a camera
    looking along +z), uv = board coordinates in m from the top-left corner."""
    corners = np.array(
        [[0, 0, 0], [0, height_m, 0], [width_m, height_m, 0], [width_m, 0, 0]], float
    )
    uv = corners[:, :2].copy()
    return _from_quads([(corners, uv)], Material.BOARD)


def sphere_mesh(material: int, stacks: int = 24, slices: int = 48) -> Mesh:
    """Unit sphere centred on the origin, flat-shaded facets."""
    th = np.linspace(0.0, np.pi, stacks + 1)
    ph = np.linspace(0.0, 2.0 * np.pi, slices + 1)

    def point(i: int, j: int) -> np.ndarray:
        return np.array(
            [np.sin(th[i]) * np.cos(ph[j]), np.sin(th[i]) * np.sin(ph[j]), np.cos(th[i])]
        )

    quads = []
    for i in range(stacks):
        for j in range(slices):
            corners = np.array([point(i, j), point(i + 1, j), point(i + 1, j + 1), point(i, j + 1)])
            if np.linalg.norm(np.cross(corners[1] - corners[0], corners[2] - corners[0])) < 1e-12:
                corners = corners[[0, 2, 3, 1]]  # a pole: the degenerate edge last
            quads.append((corners, np.zeros((4, 2))))
    return _from_quads(quads, material)
