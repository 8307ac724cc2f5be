"""Sub-pixel refinement of the support's lines: gradient peaks across each coarse line,
parabolic interpolation, robust total-least-squares fit."""

from __future__ import annotations

import cv2
import numpy as np

from capturekit.vision.steps import CORNER_LINES, LINE_NAMES, Line, NotRecognisedError

# The segment of each line between two of the corners P1–P6 (0-based).
SEGMENTS = {
    "right_outer": (0, 2),
    "right_inner": (1, 3),
    "upper_outer": (0, 4),
    "upper_inner": (1, 5),
    "lower_outer": (2, 4),
    "lower_inner": (3, 5),
}

_OFFSETS = np.arange(-4.0, 4.0001, 0.5)


def _bar_side(name: str, lines: dict[str, Line]) -> float:
    """+1 if the bar (bright) lies on the +n side of the line, −1 otherwise."""
    edge = name.split("_")[0]
    partner = lines[f"{edge}_{'inner' if name.endswith('outer') else 'outer'}"]
    mid = partner.n * partner.c  # a point of the partner line
    return float(np.sign(lines[name].signed_distance(mid[None])[0]))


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
    img = image if image.dtype == np.float32 else image.astype(np.float32)
    h, w = img.shape
    s = np.linspace(trim, 1.0 - trim, samples)
    ends = np.array([SEGMENTS[name] for name in LINE_NAMES])
    a, b = corners_uv[ends[:, 0]], corners_uv[ends[:, 1]]  # (6, 2)
    normals = np.array([lines[name].n * _bar_side(name, lines) for name in LINE_NAMES])
    stations = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]  # (6, S, 2)
    grid = stations[:, :, None, :] + _OFFSETS[None, None, :, None] * normals[:, None, None, :]
    flat = grid.reshape(-1, _OFFSETS.size, 2).astype(np.float32)
    prof = cv2.remap(
        img, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    grad = np.diff(prof, axis=1)  # rising into the bar
    k = np.argmax(grad, axis=1)
    inside = (
        (stations[..., 0] >= 0)
        & (stations[..., 0] < w)
        & (stations[..., 1] >= 0)
        & (stations[..., 1] < h)
    ).reshape(-1)
    ok = (k > 0) & (k < grad.shape[1] - 1) & inside
    kk = np.clip(k, 1, grad.shape[1] - 2)
    idx = np.arange(grad.shape[0])
    g0, g1, g2 = grad[idx, kk - 1], grad[idx, kk], grad[idx, kk + 1]
    denom = g0 - 2.0 * g1 + g2
    safe = np.where(np.abs(denom) > 1e-6, denom, 1.0)
    frac = np.clip(np.where(np.abs(denom) > 1e-6, 0.5 * (g0 - g2) / safe, 0.0), -0.5, 0.5)
    # Gradient sample k lies between offsets k and k + 1.
    step = _OFFSETS[1] - _OFFSETS[0]
    offset = _OFFSETS[kk] + 0.5 * step + frac * step
    pts = stations.reshape(-1, 2) + offset[:, None] * np.repeat(normals, samples, axis=0)
    pts, ok = pts.reshape(6, samples, 2), ok.reshape(6, samples)
    return {name: fit_line_robust(pts[i][ok[i]], name) for i, name in enumerate(LINE_NAMES)}


def fit_line_robust(points: np.ndarray, name: str = "line") -> Line:
    """Total-least-squares line, refitted without outliers beyond 3 robust σ."""
    pts = np.asarray(points, float)
    if len(pts) < 6:
        raise NotRecognisedError(f"too few edge points on {name}")
    for _ in range(2):
        c = pts.mean(axis=0)
        # The line's direction: the principal axis of the points' 2×2 scatter.
        _, evecs = np.linalg.eigh((pts - c).T @ (pts - c))
        line = Line.through(c, evecs[:, 1])
        r = line.signed_distance(pts)
        sigma = 1.4826 * np.median(np.abs(r - np.median(r))) + 1e-6
        keep = np.abs(r) < 3.0 * sigma
        if keep.all() or keep.sum() < 6:
            break
        pts = pts[keep]
    if len(pts) < 6:
        raise NotRecognisedError(f"too few consistent edge points on {name}")
    return line


__all__ = ["CORNER_LINES", "SEGMENTS", "fit_line_robust", "refine_lines"]
