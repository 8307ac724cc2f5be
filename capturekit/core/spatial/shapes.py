"""Meshes of solids of revolution (rings, cones, rods) for the target's features.

``revolved_mesh`` sweeps a polyline of the (r, z) half-plane about the z axis: a closed
rectangle gives a tube (a PAF ring's lip), a closed quadrilateral with slanted sides a
conical shell (a nozzle), a rectangle from the axis a solid cylinder (a boom). Flat-shaded
like ``core.spatial.mesh``: each triangle carries its face normal; degenerate triangles
(where the profile touches the axis) are dropped.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.spatial.mesh import Mesh


def revolved_mesh(profile_rz: ArrayLike, material: int, segments: int, closed: bool = True) -> Mesh:
    """The surface swept by the profile's edges (``closed``: the last point joins the first)
    about z, in ``segments`` facets per turn."""
    P = np.asarray(profile_rz, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or len(P) < 2:
        raise ValueError(f"expected a (k, 2) profile of (r, z) points, got shape {P.shape}")
    if segments < 3:
        raise ValueError(f"expected at least 3 segments, got {segments}")
    edges = np.stack([P, np.roll(P, -1, axis=0)], axis=1)
    if not closed:
        edges = edges[:-1]
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    c, s = np.cos(phi), np.sin(phi)

    def ring(r: np.ndarray, z: np.ndarray, j: slice) -> np.ndarray:  # (E, S, 3)
        x, y = r[:, None] * c[None, j], r[:, None] * s[None, j]
        return np.stack([x, y, np.broadcast_to(z[:, None], x.shape)], axis=-1)

    a0 = ring(edges[:, 0, 0], edges[:, 0, 1], slice(0, segments))
    a1 = ring(edges[:, 0, 0], edges[:, 0, 1], slice(1, segments + 1))
    b0 = ring(edges[:, 1, 0], edges[:, 1, 1], slice(0, segments))
    b1 = ring(edges[:, 1, 0], edges[:, 1, 1], slice(1, segments + 1))
    tris = np.concatenate(
        [np.stack([a0, a1, b1], axis=-2), np.stack([a0, b1, b0], axis=-2)], axis=0
    ).reshape(-1, 3, 3)
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 1e-12 * max(1.0, float(np.abs(P).max()) ** 2)
    tris, n = tris[keep], n[keep] / norm[keep, None]
    k = 3 * len(tris)
    return Mesh(
        tris.reshape(-1, 3).astype(np.float32),
        np.repeat(n, 3, axis=0).astype(np.float32),
        np.zeros((k, 2), np.float32),
        np.full(k, material, np.float32),
    )


def tube_mesh(
    outer_radius: float, inner_radius: float, z0: float, z1: float, material: int, segments: int
) -> Mesh:
    """A thick-walled tube along z from ``z0`` to ``z1``: outer and inner walls, both ends."""
    return revolved_mesh(
        [(inner_radius, z0), (outer_radius, z0), (outer_radius, z1), (inner_radius, z1)],
        material,
        segments,
    )


def frustum_shell_mesh(
    radius0: float, radius1: float, length: float, thickness: float, material: int, segments: int
) -> Mesh:
    """A conical shell from inner radius ``radius0`` at z = 0 to ``radius1`` at z = length,
    its wall ``thickness`` thick (measured along r), and a disc closing it at z = 0."""
    # Counter-clockwise in the (r, z) half-plane, as the tube's and the rod's profiles: the
    # triangles wound outwards (the renderer culls the faces of closed solids wound away).
    shell = revolved_mesh(
        [
            (radius0, 0.0),
            (radius0 + thickness, 0.0),
            (radius1 + thickness, length),
            (radius1, length),
        ],
        material,
        segments,
    )
    disc = revolved_mesh([(radius0, 0.0), (0.0, 0.0)], material, segments, closed=False)
    return Mesh.concat([shell, disc])


def rod_mesh(radius: float, length: float, material: int, segments: int) -> Mesh:
    """A solid cylinder along z from 0 to ``length`` (both ends capped)."""
    return revolved_mesh(
        [(0.0, 0.0), (radius, 0.0), (radius, length), (0.0, length)], material, segments
    )
