"""Circles in space and their images: conic fitting, projection and the circle's pose.

A circle of radius r, centre c and unit normal n images as a conic ``Q`` (3×3 symmetric,
``p̃ᵀ Q p̃ = 0`` for its homogeneous pixels p̃). Here:

- ``fit_conic``: the direct least-squares ellipse fit (Fitzgibbon, Pilu, Fisher 1999) of
  pixel points, on coordinates normalized for conditioning;
- ``circle_conic``: the image conic of a circle through a 3×4 projection matrix;
- ``sampson_distance``: the first-order geometric distance of pixels from a conic;
- ``circle_poses``: the circle's two poses (centre, normal) from its image conic and its
  radius in one calibrated camera — the two-fold ambiguity of a circle's perspective image,
  which a second view resolves (``vision.features.ring``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.spatial.frames import FloatArray, cross3
from capturekit.errors import DegenerateGeometryError


def plane_basis(normal: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors u, v with (u, v, n) right-handed and orthonormal."""
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = cross3(helper, n)
    u /= np.linalg.norm(u)
    return u, cross3(n, u)


def circle_conic(C: ArrayLike, centre: ArrayLike, normal: ArrayLike, radius: float) -> FloatArray:
    """The image conic (normalized to unit Frobenius norm) of a circle through ``C``."""
    P = np.asarray(C, float)
    u, v = plane_basis(normal)
    c = np.asarray(centre, float)
    H = np.column_stack([P[:, :3] @ u, P[:, :3] @ v, P[:, :3] @ c + P[:, 3]])
    Hi = np.linalg.inv(H)
    Q = Hi.T @ np.diag([1.0, 1.0, -radius * radius]) @ Hi
    Q = 0.5 * (Q + Q.T)
    return np.asarray(Q / np.linalg.norm(Q))


def sampson_distance(Q: ArrayLike, uv: ArrayLike) -> FloatArray:
    """Signed first-order distance (px) of each pixel (n, 2) from the conic ``Q``."""
    A = np.asarray(Q, float)
    p = np.asarray(uv, float)
    x, y = p[:, 0], p[:, 1]
    a, b, c = A[0, 0], A[0, 1], A[1, 1]
    d, e, f = A[0, 2], A[1, 2], A[2, 2]
    alg = a * x * x + 2 * b * x * y + c * y * y + 2 * d * x + 2 * e * y + f
    gx = 2.0 * (a * x + b * y + d)
    gy = 2.0 * (b * x + c * y + e)
    return np.asarray(alg / np.maximum(np.hypot(gx, gy), 1e-300))


def fit_conic(uv: ArrayLike) -> FloatArray:
    """The direct least-squares ellipse through pixel points (n ≥ 6, (n, 2)), as a conic."""
    p = np.asarray(uv, float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 6:
        raise DegenerateGeometryError(f"an ellipse needs at least 6 points, got {p.shape}")
    mean = p.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((p - mean) ** 2, axis=1))))
    if not np.isfinite(scale) or scale < 1e-9:
        raise DegenerateGeometryError("the points of an ellipse coincide")
    x, y = ((p - mean) / scale).T
    D1 = np.column_stack([x * x, x * y, y * y])
    D2 = np.column_stack([x, y, np.ones_like(x)])
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    try:
        T = -np.linalg.solve(S3, S2.T)
    except np.linalg.LinAlgError:
        raise DegenerateGeometryError("the points of an ellipse are collinear") from None
    M = S1 + S2 @ T
    M = np.array([M[2] / 2.0, -M[1], M[0] / 2.0])  # C⁻¹ M of the constraint 4ac − b² = 1
    _w, V = np.linalg.eig(M)
    V = np.real(V)
    cond = 4.0 * V[0] * V[2] - V[1] ** 2
    good = np.flatnonzero(cond > 0)
    if good.size == 0:
        raise DegenerateGeometryError("no ellipse fits the points")
    a1 = V[:, good[0]]
    a, b, c, d, e, f = np.concatenate([a1, T @ a1])
    Qn = np.array([[a, b / 2, d / 2], [b / 2, c, e / 2], [d / 2, e / 2, f]])
    N = np.array([[1 / scale, 0, -mean[0] / scale], [0, 1 / scale, -mean[1] / scale], [0, 0, 1]])
    Q = N.T @ Qn @ N
    return np.asarray(Q / np.linalg.norm(Q))


def ellipse_centre(Q: ArrayLike) -> FloatArray:
    """The centre (u, v) of an ellipse conic."""
    A = np.asarray(Q, float)
    return np.asarray(np.linalg.solve(A[:2, :2], -A[:2, 2]))


def ellipse_axes(Q: ArrayLike) -> tuple[float, float]:
    """The semi-axes (major, minor) in px of an ellipse conic (NaN if it is none)."""
    A = np.asarray(Q, float)
    c = ellipse_centre(A)
    k = -(c @ A[:2, :2] @ c + 2.0 * A[:2, 2] @ c + A[2, 2])
    w = np.linalg.eigvalsh(A[:2, :2] / k) if k != 0 else np.array([np.nan, np.nan])
    if not np.all(w > 0):
        return float("nan"), float("nan")
    return float(1.0 / np.sqrt(w[0])), float(1.0 / np.sqrt(w[1]))


def circle_poses(Q: ArrayLike, K: ArrayLike, radius: float) -> list[tuple[FloatArray, FloatArray]]:
    """The two (centre, normal) of a circle of ``radius`` whose image conic is ``Q``, in the
    camera's optical frame (z forward), the normal towards the camera.

    The cone of rays A = KᵀQK has eigenvalues λ1 ≥ λ2 > 0 > λ3 (Q's sign chosen so); the
    planes cutting it in circles have normals ∝ V·(±√(λ1−λ2), 0, √(λ2−λ3)). For each, the
    centre's ray is the pole A⁻¹n of the plane's vanishing line, and the distance follows
    from the radius of the section (the section of the plane n·x = 1, scaled).
    """
    if np.linalg.det(np.asarray(Q, float)[:2, :2]) <= 0.0:
        raise DegenerateGeometryError("the conic is not an ellipse's image: no definite 2×2 part")
    A = np.asarray(K, float).T @ np.asarray(Q, float) @ np.asarray(K, float)
    A = 0.5 * (A + A.T)
    w, V = np.linalg.eigh(A)
    if np.sum(w > 0) == 1:
        w, V = -w[::-1], V[:, ::-1]
    order = np.argsort(w)[::-1]
    w, V = w[order], V[:, order]
    l1, l2, l3 = w
    if not (l1 >= l2 > 0 > l3):
        raise DegenerateGeometryError(f"the conic is not an ellipse's image: eigenvalues {w}")
    out = []
    for sign in (1.0, -1.0):
        n = V @ np.array([sign * np.sqrt(l1 - l2), 0.0, np.sqrt(l2 - l3)])
        n /= np.linalg.norm(n)
        q = np.linalg.solve(A, n)
        c1 = q / (n @ q)  # the centre on the plane n·x = 1
        if c1[2] < 0:
            c1, n = -c1, -n
        u, _v = plane_basis(n)
        r1_sq = -(c1 @ A @ c1) / (u @ A @ u)
        if not r1_sq > 0:
            continue
        scale = radius / np.sqrt(r1_sq)
        centre = c1 * scale
        if n @ centre > 0:  # the normal towards the camera
            n = -n
        out.append((np.asarray(centre), np.asarray(n)))
    if not out:
        raise DegenerateGeometryError("the conic gives no circle pose")
    return out
