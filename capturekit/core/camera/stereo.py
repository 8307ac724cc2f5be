"""Stereo reconstruction by the paper's least squares (Eqs. 9–11)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.spatial.frames import FloatArray


def triangulate(
    C_left: ArrayLike, C_right: ArrayLike, uv_left: ArrayLike, uv_right: ArrayLike
) -> FloatArray:
    """3-D points (n, 3) in the frame of C from matched pixels (n, 2), Eqs. 9–11.

    Each camera gives two linear equations in (X, Y, Z) (Eq. 9); the four are solved in the
    least-squares sense, P = (KᵀK)⁻¹ KᵀU (Eq. 11). C need not be normalized.
    """
    CL, CR = np.asarray(C_left, float), np.asarray(C_right, float)
    uvL = np.atleast_2d(np.asarray(uv_left, float))
    uvR = np.atleast_2d(np.asarray(uv_right, float))
    # (C[axis] − c · C[2]) · [X Y Z 1] = 0 for (camera, axis, c) = (left, 0, u), (left, 1, v),
    # (right, 0, u), (right, 1, v): the four rows of every point at once.
    C_axis = np.stack([CL[0], CL[1], CR[0], CR[1]])  # (4, 4)
    C_2 = np.stack([CL[2], CL[2], CR[2], CR[2]])
    uv = np.concatenate([uvL, uvR], axis=1)  # (n, 4): u, v left, u, v right
    rows = C_axis[None, :, :] - uv[:, :, None] * C_2[None, :, :]  # (n, 4, 4)
    K = np.ascontiguousarray(rows[:, :, :3])  # (n, 4, 3)
    U = -rows[:, :, 3]  # (n, 4)
    KtK = np.einsum("nij,nik->njk", K, K)
    KtU = np.einsum("nij,ni->nj", K, U)
    return np.linalg.solve(KtK, KtU[..., None])[..., 0]
