"""Sub-pixel refinement of the support's lines: gradient peaks across each coarse line,
parabolic interpolation, robust total-least-squares fit.

The tracker runs this on both images of every frame, so it works on the lines in array form
(normals, offsets in ``LINE_NAMES`` order: ``steps.line_arrays``) and samples, fits and
cleans of outliers all the lines of several images in one batch of numpy operations: the
2×2 eigenproblems of the fits in closed form, the medians of the outlier test by one sort.
``refine_lines`` is the same for ``Line`` objects of one image; ``fit_line_robust`` fits one
line, as first written (the batched fit is tested against it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import cv2
import numpy as np

from capturekit.vision.steps import (
    CORNER_LINES,
    LINE_NAMES,
    SEGMENTS,
    Line,
    NotRecognisedError,
    line_arrays,
    lines_from_arrays,
)

_OFFSETS = np.arange(-4.0, 4.0001, 0.5)
_STEP = _OFFSETS[1] - _OFFSETS[0]
_SEG_A = np.array([SEGMENTS[name][0] for name in LINE_NAMES])
_SEG_B = np.array([SEGMENTS[name][1] for name in LINE_NAMES])
# The other line of the same edge (inner for outer and back), as indices into LINE_NAMES.
_PARTNER = np.array(
    [
        LINE_NAMES.index(f"{name.split('_')[0]}_{'inner' if name.endswith('outer') else 'outer'}")
        for name in LINE_NAMES
    ]
)
# The crop around the corners that holds every sample of a line and the pixels that its
# bilinear interpolation reads: the samples lie within max |offset| of the segments between
# the corners, and 3 px more cover the interpolation's neighbours with room to spare.
_CROP_MARGIN_PX = int(np.ceil(np.abs(_OFFSETS).max())) + 3
_MIN_POINTS = 6


@lru_cache(maxsize=8)
def _stations(samples: int, trim: float) -> np.ndarray:
    s = np.linspace(trim, 1.0 - trim, samples)
    s.flags.writeable = False  # shared between calls
    return s


def _crop_float32(image: np.ndarray, corners_uv: np.ndarray) -> tuple[np.ndarray, int, int]:
    """The image as float32 for ``cv2.remap``, cropped around the corners where it can be,
    and the crop's top-left pixel.

    Converting only the crop instead of the whole image saves most of the conversion. It is
    used only where it lies inside the image: then every sample's interpolation neighbours
    are inside it, at least 2 px from its edges, and remap reads the same pixels with the
    same weights as on the whole image. Otherwise the whole image is converted.
    """
    h, w = image.shape[:2]
    (u_min, v_min), (u_max, v_max) = corners_uv.min(axis=0), corners_uv.max(axis=0)
    if not (
        u_min - _CROP_MARGIN_PX >= 0
        and v_min - _CROP_MARGIN_PX >= 0
        and u_max + _CROP_MARGIN_PX <= w - 1
        and v_max + _CROP_MARGIN_PX <= h - 1
    ):  # also where a corner is NaN
        return image.astype(np.float32), 0, 0
    x0, y0 = math.floor(u_min) - _CROP_MARGIN_PX, math.floor(v_min) - _CROP_MARGIN_PX
    x1, y1 = math.ceil(u_max) + _CROP_MARGIN_PX, math.ceil(v_max) + _CROP_MARGIN_PX
    return image[y0 : y1 + 1, x0 : x1 + 1].astype(np.float32), x0, y0


def refine_line_arrays(
    images: Sequence[np.ndarray],
    normals: np.ndarray,
    offsets: np.ndarray,
    corners_uv: np.ndarray,
    samples: int = 48,
    trim: float = 0.12,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``refine_lines`` for the six lines of each of K images at once, in array form.

    ``normals`` (K, 6, 2), ``offsets`` (K, 6) and ``corners_uv`` (K, 6, 2) of image k are
    ``steps.line_arrays`` and the corners of its lines. Returns the refitted normals and
    offsets, and the number of edge points of each line (K, 6): a line with fewer than six
    has not been fitted, its values are meaningless (``check_edge_points`` raises the error
    of ``refine_lines``). One batch for both images of a stereo pair costs much less than
    two calls: most of the time goes to the number of numpy operations, not their size.
    """
    n_images = len(images)
    lines = n_images * len(LINE_NAMES)
    s = _stations(samples, trim)
    a, b = corners_uv[:, _SEG_A], corners_uv[:, _SEG_B]  # (K, 6, 2)
    # The bar's side of each line: the sign of a point of its partner line (Line's
    # signed_distance, for all lines at once).
    mid = normals[:, _PARTNER] * offsets[:, _PARTNER, None]
    bar_side = np.sign(np.einsum("kij,kij->ki", mid, normals) - offsets)
    towards_bar = (normals * bar_side[..., None]).reshape(lines, 2)
    stations = (a[..., None, :] + s[:, None] * (b - a)[..., None, :]).reshape(lines, samples, 2)
    # The sample positions station + offset · normal, (lines, S, offsets) per coordinate:
    # remap's two contiguous maps, built directly instead of sliced out of one interleaved
    # grid (the same values). Rounded to float32 first and shifted to the crop after: integer
    # shifts of float32 values below 2²⁴ are exact, so remap sees the same positions as it
    # would on the whole image.
    map_x = (stations[..., 0, None] + _OFFSETS * towards_bar[:, None, 0, None]).astype(np.float32)
    map_y = (stations[..., 1, None] + _OFFSETS * towards_bar[:, None, 1, None]).astype(np.float32)
    map_x = map_x.reshape(n_images, -1, _OFFSETS.size)  # (K, 6·S, offsets)
    map_y = map_y.reshape(n_images, -1, _OFFSETS.size)
    profiles = []
    for i, image in enumerate(images):
        crop, x0, y0 = _crop_float32(image, corners_uv[i])
        mx, my = map_x[i] - np.float32(x0), map_y[i] - np.float32(y0)
        profiles.append(cv2.remap(crop, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
    prof = profiles[0] if n_images == 1 else np.concatenate(profiles)
    grad = prof[:, 1:] - prof[:, :-1]  # rising into the bar
    peak = np.argmax(grad, axis=1)
    size = np.array([[image.shape[1], image.shape[0]] for image in images], dtype=float)
    st = stations.reshape(n_images, -1, 2)
    inside = ((st >= 0) & (st < size[:, None, :])).all(axis=2).reshape(-1)
    last = grad.shape[1] - 1
    ok = (peak > 0) & (peak < last) & inside
    kk = np.minimum(np.maximum(peak, 1), last - 1)
    rows = np.arange(grad.shape[0])
    g0, g1, g2 = grad[rows, kk - 1], grad[rows, kk], grad[rows, kk + 1]
    denom = g0 - 2.0 * g1 + g2
    curved = np.abs(denom) > 1e-6
    safe = np.where(curved, denom, 1.0)
    frac = np.clip(np.where(curved, 0.5 * (g0 - g2) / safe, 0.0), -0.5, 0.5)
    # Gradient sample k lies between offsets k and k + 1.
    offset = _OFFSETS[kk] + 0.5 * _STEP + frac * _STEP
    pts = stations + offset.reshape(lines, samples, 1) * towards_bar[:, None, :]
    n, c, count = fit_lines_robust(pts, ok.reshape(lines, samples))
    return n.reshape(normals.shape), c.reshape(offsets.shape), count.reshape(offsets.shape)


def check_edge_points(count: np.ndarray, names: Sequence[str] = LINE_NAMES) -> None:
    """Raise ``refine_lines``' error for the first line with fewer than six edge points."""
    for i, name in enumerate(names):
        if count[i] < _MIN_POINTS:
            raise NotRecognisedError(f"too few edge points on {name}")


def refine_lines(
    image: np.ndarray,
    lines: dict[str, Line],
    corners_uv: np.ndarray,
    samples: int = 48,
    trim: float = 0.12,
) -> dict[str, Line]:
    """Each line re-fitted to sub-pixel edge points sampled between its corners.

    Along the coarse line, at ``samples`` stations (the ends trimmed, where the bars meet),
    the grey level is read across it at 0.5 px steps; the edge is the peak of the gradient of
    the expected sign (dark outside, bright bar), located to sub-pixel by a parabola through
    its three samples. The points are fitted by total least squares, once more without the
    points beyond 3 robust standard deviations. All six lines are sampled in one pass.
    """
    n, c = line_arrays(lines)
    n, c, count = refine_line_arrays(
        [image], n[None], c[None], np.asarray(corners_uv, float)[None], samples, trim
    )
    check_edge_points(count[0])
    return lines_from_arrays(n[0], c[0])


def _tls(pts: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares lines through the points of weight 1 (rows of (L, S, 2)).

    The direction is the principal axis of each line's 2×2 scatter matrix
    [[sxx, sxy], [sxy, syy]]; in closed form its angle is ½·atan2(2 sxy, sxx − syy), the
    eigenvector ``np.linalg.eigh`` would return (up to its sign, which n and c share).
    """
    count = np.maximum(weight.sum(axis=1), 1.0)  # lines without points are not used
    centre = np.einsum("ls,lsk->lk", weight, pts) / count[:, None]
    d = (pts - centre[:, None, :]) * weight[..., None]
    dx, dy = d[..., 0], d[..., 1]
    sxx = np.einsum("ls,ls->l", dx, dx)
    syy = np.einsum("ls,ls->l", dy, dy)
    sxy = np.einsum("ls,ls->l", dx, dy)
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    normals = np.empty_like(centre)
    normals[:, 0] = -np.sin(theta)  # n ⟂ (cos θ, sin θ), as Line.through
    normals[:, 1] = np.cos(theta)
    return normals, np.einsum("lk,lk->l", normals, centre)


def _masked_median(values: np.ndarray, mask: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Median of each row's values where mask (``np.median`` on each row's selection)."""
    ordered = np.sort(np.where(mask, values, np.inf), axis=1)
    rows = np.arange(len(count))
    # The middle one, or the mean of the middle two.
    return 0.5 * (ordered[rows, (count - 1) // 2] + ordered[rows, count // 2])


def fit_lines_robust(
    points: np.ndarray, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``fit_line_robust`` on many lines at once: rows of points (L, S, 2) where valid.

    Returns normals (L, 2), offsets (L,) and the number of valid points (L,); lines with
    fewer than six are not fitted (``check_edge_points``). A line is fitted once, and
    refitted once without its outliers when it has some and at least six points remain;
    ``fit_line_robust``'s outlier test after that refit only prunes points it no longer uses,
    so it is not repeated here.
    """
    count = valid.sum(axis=1)
    pts = np.where(valid[..., None], points, 0.0)  # invalid samples may hold anything
    normals, offsets = _tls(pts, valid.astype(float))
    r = np.einsum("lsk,lk->ls", pts, normals) - offsets[:, None]
    med = _masked_median(r, valid, count)
    sigma = 1.4826 * _masked_median(np.abs(r - med[:, None]), valid, count) + 1e-6
    keep = valid & (np.abs(r) < 3.0 * sigma[:, None])
    kept = keep.sum(axis=1)
    refit = (kept < count) & (kept >= _MIN_POINTS)
    if refit.any():
        n2, c2 = _tls(pts, np.where(refit[:, None], keep, valid).astype(float))
        normals = np.where(refit[:, None], n2, normals)
        offsets = np.where(refit, c2, offsets)
    return normals, offsets, count


def fit_line_robust(points: np.ndarray, name: str = "line") -> Line:
    """Total-least-squares line, refitted without outliers beyond 3 robust σ."""
    pts = np.asarray(points, float)
    if len(pts) < _MIN_POINTS:
        raise NotRecognisedError(f"too few edge points on {name}")
    for _ in range(2):
        c = pts.mean(axis=0)
        # The line's direction: the principal axis of the points' 2×2 scatter.
        _, evecs = np.linalg.eigh((pts - c).T @ (pts - c))
        line = Line.through(c, evecs[:, 1])
        r = line.signed_distance(pts)
        sigma = 1.4826 * np.median(np.abs(r - np.median(r))) + 1e-6
        keep = np.abs(r) < 3.0 * sigma
        if keep.all() or keep.sum() < _MIN_POINTS:
            break
        pts = pts[keep]
    if len(pts) < _MIN_POINTS:
        raise NotRecognisedError(f"too few consistent edge points on {name}")
    return line


__all__ = [
    "CORNER_LINES",
    "SEGMENTS",
    "check_edge_points",
    "fit_line_robust",
    "fit_lines_robust",
    "refine_line_arrays",
    "refine_lines",
]
