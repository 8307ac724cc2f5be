"""The solids, planar faces and feature edges of a triangle mesh, for the analytic edge
anti-aliasing (docs/rendering.md, anti-aliasing).

A *solid* is a connected set of triangles (sharing edges); a *face* a connected set of
coplanar triangles of one material (a box side, the front of the support frame, a cylinder
facet); a *feature edge* a triangle edge between two different faces, or on the boundary
of one (an open surface, seen from both sides: the calibration board). For each feature
edge and each of its two faces the renderer needs the face's outward normal (the meshes'
triangles carry it: ``core.spatial.mesh`` winds every closed solid's quads outwards), its
material, and a point of the face off the edge (the third corner of one of its triangles
there), to know on which side of the edge's image the face lies and how it is lit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capturekit.core.spatial.mesh import Mesh

# Vertices closer than this (m, in the mesh's frame) are the same vertex.
_WELD_M = 1e-7
# Two triangles sharing an edge are coplanar when their unit normals agree to this.
_COPLANAR = 1e-6


@dataclass(frozen=True)
class MeshEdges:
    """Per triangle its solid and face (0-based, local to the mesh); per feature edge its
    end points, and for each of its two sides (equal on a boundary) the face, the face's
    unit normal, material and a point of it off the edge, all in the mesh's frame."""

    triangle_solid: np.ndarray  # (t,) int64
    triangle_face: np.ndarray  # (t,) int64
    edges_xyz: np.ndarray  # (e, 2, 3) float32: the end points
    edge_solid: np.ndarray  # (e,) int64
    edge_faces: np.ndarray  # (e, 2) int64
    edge_normals: np.ndarray  # (e, 2, 3) float32
    edge_materials: np.ndarray  # (e, 2) float32
    edge_inner_xyz: np.ndarray  # (e, 2, 3) float32: a point of each face off the edge
    n_solids: int
    n_faces: int


def _edge_vertex_pairs(mesh: Mesh) -> np.ndarray:
    """For each of the 3t triangle edges, its sorted pair of welded vertex ids (3t, 2):
    edge k of triangle i (from its corner k to corner k + 1) at row 3i + k."""
    keys = np.round(mesh.positions_xyz.astype(np.float64) / _WELD_M).astype(np.int64)
    _, vid = np.unique(keys, axis=0, return_inverse=True)
    tri = vid.reshape(-1, 3)
    pairs = np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1).reshape(-1, 2)
    return np.sort(pairs, axis=1)


def _components(t: int, a: np.ndarray, b: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of t nodes joined by the pairs (a, b)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(a.size), (a, b)), shape=(t, t))
    n, label = connected_components(graph, directed=False)
    return int(n), label.astype(np.int64)


def mesh_edges(mesh: Mesh) -> MeshEdges:
    """Solids, faces and feature edges of ``mesh`` (module doc)."""
    t = mesh.n_triangles
    if t == 0:
        return _edge_records(
            mesh, np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64), [], 0, 0
        )
    normals = mesh.normals_xyz[0::3].astype(np.float64)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    material = mesh.material[0::3]
    pairs = _edge_vertex_pairs(mesh)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))  # the 3t edges, equal ones together
    sorted_pairs = pairs[order]
    new = np.r_[True, np.any(sorted_pairs[1:] != sorted_pairs[:-1], axis=1)]
    starts = np.flatnonzero(new)
    # Each triangle joined to the first one around the same edge: solids; if coplanar and
    # of the same material: faces.
    tri, first = order // 3, order[starts[np.cumsum(new) - 1]] // 3
    cos = np.abs(np.einsum("ij,ij->i", normals[tri], normals[first]))
    flat = (np.abs(cos - 1.0) < _COPLANAR) & (material[tri] == material[first])
    n_solids, solid = _components(t, tri, first)
    n_faces, face = _components(t, tri[flat], first[flat])
    rows: list[tuple[int, int, int]] = []  # (edge row 3i + k, triangle of side 0, of side 1)
    for g in np.split(order, starts[1:]):
        by_face: dict[int, int] = {}
        for k in g:
            by_face.setdefault(int(face[k // 3]), int(k))
        if len(g) > 1 and len(by_face) == 1:
            continue  # inside one face
        ks = list(by_face.values())
        if len(ks) == 1:
            ks = ks * 2  # a boundary
        rows += [(ks[0], a, b) for i, a in enumerate(ks) for b in ks[i + 1 :]]
    return _edge_records(mesh, normals, solid, face, rows, n_solids, n_faces)


def _edge_records(
    mesh: Mesh,
    normals: np.ndarray,
    solid: np.ndarray,
    face: np.ndarray,
    rows: list[tuple[int, int, int]],
    n_solids: int,
    n_faces: int,
) -> MeshEdges:
    """The arrays of ``MeshEdges`` from each feature edge's row and its sides' edge rows."""
    pos = mesh.positions_xyz.reshape(-1, 3, 3)
    r = np.asarray(rows, np.int64).reshape(-1, 3)
    tri0, corner = r[:, 0] // 3, r[:, 0] % 3
    ends = np.stack([pos[tri0, corner], pos[tri0, (corner + 1) % 3]], axis=1)
    sides = r[:, 1:]  # edge rows of the two sides' triangles
    tris, corners = sides // 3, sides % 3
    return MeshEdges(
        triangle_solid=solid,
        triangle_face=face,
        edges_xyz=ends.astype(np.float32),
        edge_solid=solid[tri0],
        edge_faces=face[tris],
        edge_normals=normals[tris].astype(np.float32),
        edge_materials=mesh.material[0::3][tris].astype(np.float32),
        edge_inner_xyz=pos[tris, (corners + 2) % 3].astype(np.float32),
        n_solids=n_solids,
        n_faces=n_faces,
    )
