"""One scalar on the measurements' covariance, matched to their innovations.

A pose measurement arrives with a covariance R from the vision's noise model, fitted over
many viewpoints and image-noise levels (docs/vision.md); in one mission's conditions its
errors can be consistently smaller or larger. The filter then keeps the shape and the
range scaling of each R and multiplies it by one scale s, chosen so that the accepted
innovations r of the last ``window`` measurements have the normalised size they should:

    mean_k  r_kᵀ (H P_k Hᵀ + s R_k)⁻¹ r_k  =  6    (the pose's degrees of freedom),

the covariance matching of Mehra (1972) reduced to one scalar, clipped to ``bounds``.
With P_k the prior covariance at each update, whitening by R_k and diagonalising turns each
term into Σ_i y_ki² / (λ_ki + s): the equation is solved by bisection on s. Until the
window is full, s = 1 (each R as given): a scale matched on the first few poses, while the
filter converges, would make it confident too early.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.spatial.frames import FloatArray

DOF = 6


class MeasurementNoiseScale:
    """The scale s of the module docstring; ``window`` 0 keeps it at 1."""

    def __init__(self, window: int, bounds: tuple[float, float]):
        self.window = int(window)
        self.lo, self.hi = float(bounds[0]), float(bounds[1])
        self._terms: deque[tuple[FloatArray, FloatArray]] = deque(maxlen=max(self.window, 1))
        self.scale = 1.0

    def reset(self) -> None:
        """Forget the innovations: the scale is 1 until the window is full again (a new
        source of measurements, whose R is not the last one's)."""
        self._terms.clear()
        self.scale = 1.0

    def add(self, residual: ArrayLike, HPHt: ArrayLike, R: ArrayLike) -> None:
        """An accepted innovation ``residual`` (6,) with its prior ``HPHt`` and the
        measurement's own ``R`` (unscaled); the scale is solved again."""
        if self.window <= 0:
            return
        L = np.linalg.cholesky(np.asarray(R, dtype=float))
        A = np.linalg.solve(L, np.linalg.solve(L, np.asarray(HPHt, dtype=float)).T)
        lam, U = np.linalg.eigh(0.5 * (A + A.T))
        y = U.T @ np.linalg.solve(L, np.asarray(residual, dtype=float))
        self._terms.append((y * y, np.maximum(lam, 0.0)))
        if len(self._terms) == self.window:
            self.scale = self._solve()

    def _solve(self) -> float:
        y2 = np.array([t[0] for t in self._terms])
        lam = np.array([t[1] for t in self._terms])

        def nis(s: float) -> float:  # mean normalised innovation squared at scale s
            return float(np.sum(y2 / (lam + s)) / len(y2))

        if nis(self.lo) <= DOF:
            return self.lo
        if nis(self.hi) >= DOF:
            return self.hi
        a, b = math.log(self.lo), math.log(self.hi)
        for _ in range(40):
            m = 0.5 * (a + b)
            if nis(math.exp(m)) > DOF:
                a = m
            else:
                b = m
        return math.exp(0.5 * (a + b))
