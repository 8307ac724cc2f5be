"""Stereo reconstruction by the paper's least squares (Eqs. 9–11)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.frames import FloatArray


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
    rows = []
    rhs = []
    for C, uv in ((CL, uvL), (CR, uvR)):
        for axis in (0, 1):
            # (C[axis] − c · C[2]) · [X Y Z 1] = 0, c = u or v.
            row = C[axis][None, :] - uv[:, axis : axis + 1] * C[2][None, :]
            rows.append(row[:, :3])
            rhs.append(-row[:, 3])
    K = np.stack(rows, axis=1)  # (n, 4, 3)
    U = np.stack(rhs, axis=1)  # (n, 4)
    KtK = np.einsum("nij,nik->njk", K, K)
    KtU = np.einsum("nij,ni->nj", K, U)
    return np.linalg.solve(KtK, KtU[..., None])[..., 0]
