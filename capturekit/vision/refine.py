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
from dataclasses import dataclass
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
_MIDS = _OFFSETS[:-1] + 0.5 * _STEP  # where the gradient samples lie
_OFFSETS32 = _OFFSETS.astype(np.float32)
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
READ_MARGIN_PX = int(np.ceil(np.abs(_OFFSETS).max())) + 3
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
        u_min - READ_MARGIN_PX >= 0
        and v_min - READ_MARGIN_PX >= 0
        and u_max + READ_MARGIN_PX <= w - 1
        and v_max + READ_MARGIN_PX <= h - 1
    ):  # also where a corner is NaN
        return image.astype(np.float32), 0, 0
    x0, y0 = math.floor(u_min) - READ_MARGIN_PX, math.floor(v_min) - READ_MARGIN_PX
    x1, y1 = math.ceil(u_max) + READ_MARGIN_PX, math.ceil(v_max) + READ_MARGIN_PX
    return image[y0 : y1 + 1, x0 : x1 + 1].astype(np.float32), x0, y0


@dataclass(frozen=True)
class LineSamples:
    """The six lines of K images re-fitted to their edge points, with what the model fit
    and its verification need of each fit (arrays (K, 6, ...) in ``LINE_NAMES`` order).

    ``normals``, ``offsets``: the fitted lines; ``count``: edge points found (a line with
    fewer than six is not fitted, its values are meaningless); ``used``: the points the
    final fit kept (the others lay beyond 3 robust σ); ``inside``: the stations inside the
    image; ``centre`` (K, 6, 2): the kept points' centroid; ``along_std``, ``across_std``:
    the kept points' spread along the line and their RMS distance from it (px). The squared
    distances of the kept points from any line n · p = c sum to
    ``used`` · (d(centre)² + along_std² (n · t)²) + a term that hardly depends on the line,
    t the fitted direction: two virtual points, centre ± along_std · t, carry a fit's
    information (``model_fit``).
    """

    normals: np.ndarray
    offsets: np.ndarray
    count: np.ndarray
    used: np.ndarray
    inside: np.ndarray
    centre: np.ndarray
    along_std: np.ndarray
    across_std: np.ndarray

    @property
    def directions(self) -> np.ndarray:
        """Unit directions (K, 6, 2), Line.direction's convention."""
        out = np.empty_like(self.normals)
        out[..., 0] = -self.normals[..., 1]
        out[..., 1] = self.normals[..., 0]
        return out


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
    fit = sample_lines(images, normals, offsets, corners_uv, samples, trim)
    return fit.normals, fit.offsets, fit.count


def sample_lines(
    images: Sequence[np.ndarray],
    normals: np.ndarray,
    offsets: np.ndarray,
    corners_uv: np.ndarray,
    samples: int = 48,
    trim: float = 0.12,
    group: int = 1,
    window: np.ndarray | None = None,
    smooth: bool = False,
    hidden: np.ndarray | None = None,
    grey_levels: bool = False,
    centroid: bool = False,
) -> LineSamples:
    """``refine_line_arrays`` with the statistics of each fit (``LineSamples``); ``group``,
    ``window``, ``smooth``, ``hidden``, ``grey_levels`` and ``centroid`` as in
    ``_edge_points``."""
    pts, ok, inside = _edge_points(
        images,
        normals,
        offsets,
        corners_uv,
        samples,
        trim,
        group,
        window,
        smooth,
        hidden,
        grey_levels,
        centroid,
    )
    shape = offsets.shape
    fit = _fit_lines(pts, ok)
    return LineSamples(
        fit.normals.reshape(normals.shape),
        fit.offsets.reshape(shape),
        fit.count.reshape(shape),
        fit.used.reshape(shape),
        inside.reshape(shape),
        fit.centre.reshape(normals.shape),
        fit.along_std.reshape(shape),
        fit.across_std.reshape(shape),
    )


def _profiles(
    images: Sequence[np.ndarray],
    stations: np.ndarray,
    towards_bar: np.ndarray,
    corners_uv: np.ndarray,
    grey_levels: bool,
) -> np.ndarray:
    """The grey levels (lines · S, offsets) float32 across each line at its stations
    (lines, S, 2), along ``towards_bar`` (lines, 2), read from each image (``_edge_points``)."""
    n_images = len(images)
    # The sample positions station + offset · normal, (lines, S, offsets) per coordinate:
    # remap's two contiguous maps, built directly instead of sliced out of one interleaved
    # grid (the same values). Rounded to float32 first and shifted to the crop after: integer
    # shifts of float32 values below 2²⁴ are exact, so remap sees the same positions as it
    # would on the whole image.
    if grey_levels:
        # The same positions to float32's rounding, computed in float32 (no float64 grid).
        st32, tb32 = stations.astype(np.float32), towards_bar.astype(np.float32)
        map_x = st32[..., 0, None] + _OFFSETS32 * tb32[:, None, 0, None]
        map_y = st32[..., 1, None] + _OFFSETS32 * tb32[:, None, 1, None]
    else:
        map_x = (stations[..., 0, None] + _OFFSETS * towards_bar[:, None, 0, None]).astype(
            np.float32
        )
        map_y = (stations[..., 1, None] + _OFFSETS * towards_bar[:, None, 1, None]).astype(
            np.float32
        )
    map_x = map_x.reshape(n_images, -1, _OFFSETS.size)  # (K, 6·S, offsets)
    map_y = map_y.reshape(n_images, -1, _OFFSETS.size)
    profiles = []
    for i, image in enumerate(images):
        if grey_levels and image.dtype == np.uint8:
            # Read from the 8-bit image itself, the values rounded to whole grey levels:
            # 0.29 grey levels of rounding noise beside the images' σ of 20 or more.
            profiles.append(
                cv2.remap(
                    image, map_x[i], map_y[i], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
                )
            )
            continue
        crop, x0, y0 = _crop_float32(image, corners_uv[i])
        mx, my = map_x[i] - np.float32(x0), map_y[i] - np.float32(y0)
        profiles.append(cv2.remap(crop, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
    prof = profiles[0] if n_images == 1 else np.concatenate(profiles)
    return prof if prof.dtype == np.float32 else prof.astype(np.float32)


def _edge_points(
    images: Sequence[np.ndarray],
    normals: np.ndarray,
    offsets: np.ndarray,
    corners_uv: np.ndarray,
    samples: int,
    trim: float,
    group: int = 1,
    window: np.ndarray | None = None,
    smooth: bool = False,
    hidden: np.ndarray | None = None,
    grey_levels: bool = False,
    centroid: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sub-pixel edge points (lines, S, 2) across each line, which of them are valid,
    and the number of stations of each line inside its image (lines,).

    ``group`` > 1: the profiles of each run of ``group`` neighbouring stations are averaged
    before the edge is located (S / group points per line, each ``group`` times less noisy
    in variance): at a low contrast to noise the single profiles' gradient peaks jump to
    the noise. ``window`` (K, 6, 2): per line the lowest and highest offset (px, towards
    the bar) at which its edge may be found (None: anywhere in the ± 4 px sampled).
    ``smooth``: ``peak_offsets``' smoothing of the gradient. ``hidden`` (K, 6, S / group):
    stations known to be hidden (by the target's own body), which are no stations.
    ``grey_levels``: an 8-bit image is sampled as it is, each sample rounded to a grey
    level, instead of converted to float32 first (the conversion of the support's whole
    bounding box costs more than the sampling at close range). ``centroid``: as in
    ``peak_offsets``."""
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
    prof = _profiles(images, stations, towards_bar, corners_uv, grey_levels)
    size = np.array([[image.shape[1], image.shape[0]] for image in images], dtype=float)
    st = stations.reshape(n_images, -1, 2)
    inside = ((st >= 0) & (st < size[:, None, :])).all(axis=2).reshape(-1)
    if group > 1:
        samples //= group
        # Summed, not averaged: the peak's place does not depend on the profile's scale.
        prof = prof.reshape(lines * samples, group, -1).sum(axis=1)
        stations = stations.reshape(lines, samples, group, 2).mean(axis=2)
        inside = inside.reshape(lines * samples, group).all(axis=1)
    if hidden is not None:
        inside &= ~hidden.reshape(-1)  # behind something the model knows: no station
    offset, ok = peak_offsets(
        prof, None if window is None else window.reshape(lines, 2), smooth, centroid
    )
    ok &= inside
    pts = stations + offset.reshape(lines, samples, 1) * towards_bar[:, None, :]
    return pts, ok.reshape(lines, samples), inside.reshape(lines, samples).sum(axis=1)


def peak_offsets(
    profiles: np.ndarray,
    window: np.ndarray | None = None,
    smooth: bool = False,
    centroid: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """The edge in each profile (rows, sampled at ``_OFFSETS`` across a line, rising into
    the bar): the offset (px) of the largest rise between neighbouring samples, refined by a
    parabola through it and its two neighbours, and whether it is one (not at the ends of
    the profile, nor of its ``window``: (rows, 2) lowest and highest offset allowed, or the
    same for each of equal runs of rows).

    ``smooth``: the rises smoothed by [1, 2, 1] / 4 first (a derivative over 1 px instead of
    0.5 px: at the images' noise the 0.5 px differences of bilinear samples, of nearly the
    same pixels, are mostly noise). ``centroid``: the edge is the centroid of the (raw,
    positive) rises within ``CENTROID_REACH`` samples of the peak, not the parabola's vertex:
    the parabola through three samples of a sharp edge's rise locks to the pixels, by up to
    0.17 px with the edge's place in its pixel (a line along the pixel rows or columns keeps
    that bias all along), where the centroid of the whole rise has none. ``walls`` computes
    where this peak lies on a wall's two steps with this function, so that the model and the
    measurement agree.
    """
    raw = profiles[:, 1:] - profiles[:, :-1]  # rising into the bar
    grad = raw
    if smooth:
        grad = raw.copy()
        inner = grad[:, 1:-1]
        inner *= 0.5
        inner += 0.25 * (raw[:, :-2] + raw[:, 2:])
    last = grad.shape[1] - 1
    rows = np.arange(grad.shape[0])
    if window is None:
        peak = np.argmax(grad, axis=1)
        ok = (peak > 0) & (peak < last)
    else:
        # Gradient sample k lies between offsets k and k + 1; a peak needs its neighbours
        # inside the window too (the parabola). ``window`` holds one row per profile, or
        # one per run of rows of equal length (a line's stations).
        per = grad.shape[0] // window.shape[0]
        allowed = (_MIDS[None, :] >= window[:, :1]) & (_MIDS[None, :] <= window[:, 1:])
        masked = np.where(allowed[:, None, :], grad.reshape(window.shape[0], per, -1), -np.inf)
        peak = np.argmax(masked.reshape(grad.shape), axis=1)
        below, above = np.maximum(peak - 1, 0), np.minimum(peak + 1, last)
        owner = rows // per
        ok = (peak > 0) & (peak < last) & allowed[owner, below] & allowed[owner, above]
    if centroid:
        if window is None:
            return _centroids(raw, peak, rows, None, 1), ok
        return _centroids(raw, peak, rows, allowed, per), ok
    kk = np.minimum(np.maximum(peak, 1), last - 1)
    g0, g1, g2 = grad[rows, kk - 1], grad[rows, kk], grad[rows, kk + 1]
    denom = g0 - 2.0 * g1 + g2
    curved = np.abs(denom) > 1e-6
    safe = np.where(curved, denom, 1.0)
    frac = np.clip(np.where(curved, 0.5 * (g0 - g2) / safe, 0.0), -0.5, 0.5)
    # Gradient sample k lies between offsets k and k + 1.
    return _OFFSETS[kk] + 0.5 * _STEP + frac * _STEP, ok


CENTROID_REACH = 3  # samples (0.5 px) either side of the peak: the rise's whole blur
_REACH = np.arange(-CENTROID_REACH, CENTROID_REACH + 1)


def _centroids(
    raw: np.ndarray, peak: np.ndarray, rows: np.ndarray, allowed: np.ndarray | None, per: int
) -> np.ndarray:
    """The offsets of the centroids of the positive rises ``raw`` within ``CENTROID_REACH``
    samples of each row's peak (and inside its window)."""
    idx = peak[:, None] + _REACH[None, :]
    inside = (idx >= 0) & (idx < raw.shape[1])
    idx = np.clip(idx, 0, raw.shape[1] - 1)
    if allowed is not None:
        inside &= allowed[rows // per][np.arange(len(rows))[:, None], idx]
    g = np.where(inside, np.maximum(raw[rows[:, None], idx], 0.0), 0.0)
    total = g.sum(axis=1)
    weighted = (g * _MIDS[idx]).sum(axis=1)
    return np.where(total > 0, weighted / np.where(total > 0, total, 1.0), _MIDS[peak])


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


def _tls(
    pts: np.ndarray, weight: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Total-least-squares lines through the points of weight 1 (rows of (L, S, 2)).

    The direction is the principal axis of each line's 2×2 scatter matrix
    [[sxx, sxy], [sxy, syy]]; in closed form its angle is ½·atan2(2 sxy, sxx − syy), the
    eigenvector ``np.linalg.eigh`` would return (up to its sign, which n and c share).
    Also returns the centroids and the scatter's two eigenvalues (largest first), the sums
    of the squared coordinates along and across each line.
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
    half_sum, root = 0.5 * (sxx + syy), np.hypot(0.5 * (sxx - syy), sxy)
    return (
        normals,
        np.einsum("lk,lk->l", normals, centre),
        centre,
        half_sum + root,
        np.maximum(half_sum - root, 0.0),
    )


def _masked_median(values: np.ndarray, mask: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Median of each row's values where mask (``np.median`` on each row's selection)."""
    ordered = np.sort(np.where(mask, values, np.inf), axis=1)
    rows = np.arange(len(count))
    # The middle one, or the mean of the middle two.
    return 0.5 * (ordered[rows, (count - 1) // 2] + ordered[rows, count // 2])


@dataclass(frozen=True)
class _Fits:
    normals: np.ndarray
    offsets: np.ndarray
    count: np.ndarray
    used: np.ndarray
    centre: np.ndarray
    along_std: np.ndarray
    across_std: np.ndarray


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
    fit = _fit_lines(points, valid)
    return fit.normals, fit.offsets, fit.count


def _fit_lines(points: np.ndarray, valid: np.ndarray) -> _Fits:
    """``fit_lines_robust`` with the statistics of the final fits (``LineSamples``)."""
    count = valid.sum(axis=1)
    pts = np.where(valid[..., None], points, 0.0)  # invalid samples may hold anything
    normals, offsets, centre, s_along, s_across = _tls(pts, valid.astype(float))
    r = np.einsum("lsk,lk->ls", pts, normals) - offsets[:, None]
    med = _masked_median(r, valid, count)
    sigma = 1.4826 * _masked_median(np.abs(r - med[:, None]), valid, count) + 1e-6
    keep = valid & (np.abs(r) < 3.0 * sigma[:, None])
    kept = keep.sum(axis=1)
    refit = (kept < count) & (kept >= _MIN_POINTS)
    used = np.where(refit, kept, count)
    if refit.any():
        n2, c2, m2, a2, b2 = _tls(pts, np.where(refit[:, None], keep, valid).astype(float))
        normals = np.where(refit[:, None], n2, normals)
        offsets = np.where(refit, c2, offsets)
        centre = np.where(refit[:, None], m2, centre)
        s_along, s_across = np.where(refit, a2, s_along), np.where(refit, b2, s_across)
    n_used = np.maximum(used, 1)
    return _Fits(
        normals,
        offsets,
        count,
        used,
        centre,
        np.sqrt(s_along / n_used),
        np.sqrt(s_across / n_used),
    )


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
    "LineSamples",
    "check_edge_points",
    "fit_line_robust",
    "fit_lines_robust",
    "refine_line_arrays",
    "refine_lines",
    "sample_lines",
]
