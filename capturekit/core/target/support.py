"""The target's triangular solar-panel support and the frames built on it (Eqs. 18–31).

The same functions define the truth (applied to the true corner points) and the
measurement (applied to triangulated corner points), so that truth and vision can only
differ by what the vision gets wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.spatial.frames import FloatArray, cross3
from capturekit.errors import DegenerateGeometryError


@dataclass(frozen=True)
class SupportFrames:
    """Σ_R2 and Σ_Cap in the frame the corner points were given in (Eqs. 22–31)."""

    T_points_from_r2: FloatArray
    T_points_from_cap: FloatArray
    centre_triangle_xyz: FloatArray  # (3, 3): rows Q1, Q2, Q3 (Eqs. 18–20)

    def translated(self, shift_xyz: ArrayLike) -> SupportFrames:
        """The frames of the corner points all moved by one vector, without recomputing them.

        Eqs. 18–31 build the axes from differences of midpoints of the points, which a common
        shift leaves unchanged, and the origins from midpoints, which it moves by the shift:
        ``frames_from_corner_points(P + v)`` is ``frames_from_corner_points(P).translated(v)``
        to rounding.
        """
        v = np.asarray(shift_xyz, dtype=float)
        T_r2, T_cap = self.T_points_from_r2.copy(), self.T_points_from_cap.copy()
        T_r2[:3, 3] += v
        T_cap[:3, 3] += v
        return SupportFrames(T_r2, T_cap, self.centre_triangle_xyz + v)


def _unit(v: FloatArray, what: str) -> FloatArray:
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-12:
        raise DegenerateGeometryError(f"{what} has zero length: the support triangle is degenerate")
    return v / n


def _transform(x: FloatArray, y: FloatArray, z: FloatArray, origin: FloatArray) -> FloatArray:
    """``transform(np.column_stack([x, y, z]), origin)``, in fewer steps."""
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, origin
    return T


def frames_from_corner_points(corners_xyz: ArrayLike) -> SupportFrames:
    """Σ_R2 and Σ_Cap from the six corner points P1–P6 (rows, in any frame W).

    P1/P2 are the outer/inner corners at Q1, P3/P4 at Q2 and P5/P6 at Q3 (Eqs. 18–20).
    Eq. 28 is used with the normalisation by ‖Q3Q2‖, which the printed ‖Q2‖ means.
    """
    P = np.asarray(corners_xyz, dtype=float)
    if P.shape != (6, 3):
        raise DegenerateGeometryError(f"expected 6 corner points of shape (6, 3), got {P.shape}")
    Q = 0.5 * (P[0::2] + P[1::2])  # rows Q1, Q2, Q3
    Q1, Q2, Q3 = Q
    M = 0.5 * (Q1 + Q2)
    r_r2 = 0.5 * (Q3 + M)
    n_r2 = _unit(cross3(Q1 - Q3, Q2 - Q3), "Q3Q1 × Q3Q2")
    o_r2 = _unit(M - Q3, "Q3M")
    a_r2 = cross3(n_r2, o_r2)
    # Q3M lies in the triangle's plane, so n ⟂ o exactly; the cross product keeps it a rotation.

    r_cap = 0.5 * (Q3 + Q2)
    n_cap = _unit(Q2 - Q3, "Q3Q2")
    o_cap = n_r2
    a_cap = cross3(n_cap, o_cap)
    return SupportFrames(
        T_points_from_r2=_transform(n_r2, o_r2, a_r2, r_r2),
        T_points_from_cap=_transform(n_cap, o_cap, a_cap, r_cap),
        centre_triangle_xyz=Q,
    )


def support_corner_points(centre_triangle_xyz: ArrayLike, bar_width_m: float) -> FloatArray:
    """True corner points P1–P6 of a flat triangular frame of bars of the given width.

    ``centre_triangle_xyz`` holds the centre-line vertices Q1, Q2, Q3 as rows. Each bar's
    edges lie ``bar_width_m / 2`` either side of its centre line, so each outer/inner pair
    of corners lies on the vertex's angle bisector, symmetric about Q_k: Q_k is exactly their
    midpoint, as Eqs. 18–20 require. P1, P3, P5 are the outer corners.
    """
    Q = np.asarray(centre_triangle_xyz, dtype=float)
    centroid = Q.mean(axis=0)
    half = 0.5 * bar_width_m
    corners = np.empty((6, 3))
    for k in range(3):
        e1 = _unit(Q[(k + 1) % 3] - Q[k], "triangle edge")
        e2 = _unit(Q[(k + 2) % 3] - Q[k], "triangle edge")
        inward = _unit(e1 + e2, "angle bisector")
        sin_half = np.sqrt(max(0.0, 0.5 * (1.0 - float(np.dot(e1, e2)))))
        offset = half / sin_half
        outward = -inward if np.dot(inward, centroid - Q[k]) > 0 else inward
        corners[2 * k] = Q[k] + offset * outward
        corners[2 * k + 1] = Q[k] - offset * outward
    return corners
