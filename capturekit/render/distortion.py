"""Lens distortion of rendered images (docs/rendering.md, camera model).

OpenGL draws the ideal pinhole image; a distorted camera's image is resampled from it: each
pixel of the distorted output takes the ideal pixel its ray comes from (the inverse of the
lens model, ``cv2.undistortPoints``), bilinearly interpolated (``cv2.remap``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.camera.pinhole import distort_pixels
from capturekit.core.spatial.frames import FloatArray


def distortion_maps(
    K: ArrayLike, dist: ArrayLike, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """(map_x, map_y), float32 (height, width): for each pixel of the distorted image, the
    ideal pinhole pixel (same K) it comes from, for ``cv2.remap``."""
    import cv2

    K = np.asarray(K, dtype=float)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    grid = np.column_stack([u.ravel(), v.ravel()]).reshape(-1, 1, 2)
    d = np.asarray(dist, dtype=float)
    ideal: FloatArray = np.asarray(cv2.undistortPoints(grid, K, d, None, K), float).reshape(-1, 2)
    # cv2.undistortPoints stops after 5 fixed-point iterations (~0.01 px left at the
    # corners for |k1| ~ 0.1): a few more, against the forward model, to convergence.
    target = grid.reshape(-1, 2)
    for _ in range(20):
        step = target - distort_pixels(K, d, ideal)
        ideal = ideal + step
        if np.abs(step).max() < 1e-6:
            break
    maps = ideal.reshape(height, width, 2)
    return (
        np.ascontiguousarray(maps[..., 0], dtype=np.float32),
        np.ascontiguousarray(maps[..., 1], dtype=np.float32),
    )


def ideal_margin_px(map_x: FloatArray, map_y: FloatArray, width: int, height: int) -> int:
    """Pixels by which the ideal image must extend beyond the output on every side so that
    every distorted pixel samples a rendered one (barrel distortion looks wider)."""
    over = max(
        0.0,
        float(-map_x.min()),
        float(-map_y.min()),
        float(map_x.max()) - (width - 1),
        float(map_y.max()) - (height - 1),
    )
    return int(np.ceil(over)) + 2 if over > 0.0 else 0
