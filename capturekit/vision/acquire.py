"""Autonomous acquisition: the support found anywhere in an image, without the operator's
reference points (``vision.acquisition = "auto"``).

The support is a frame of bright bars around a triangular opening. Each image is
median-filtered and thresholded three ways: Otsu, halfway between the background and Otsu
(a dimly lit support), and Otsu on the white top-hat, the image less its morphological
opening by a square wider than any bar, which keeps thin bright structures and drops large
ones (the bus behind the support). Every hole of the bright regions is a candidate opening:
its convex outline, reduced to a polygon of three to six sides, where the sides beyond three
are edges of what is seen through or in front of the opening (the bus near the apex). Each
three of its sides whose triangle holds the outline give an opening; its sides, fitted to
the hole's boundary, are the inner lines, and each outer line is its inner line moved out
by the bar's width measured across the bar in the mask. Which side is the right edge
(Q1–Q2, at the panel) is not decided here: each opening gives three hypotheses, one per
side, with the upper and lower edges ordered by image row as in the paper's recognition.
The algorithms start model fits from them and keep a pose only if it passes the model's
checks (``subpixel``, ``verify``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np

from capturekit.vision.steps import Line

MIN_HOLE_AREA_PX = 40.0
MAX_HOLES = 8  # per image, largest first (each gives one triangle or more)
MAX_SIDES = 6
# A triangle of three of the outline's sides must cover the outline: at least this much of
# its area is the hole (the rest is hidden by what cuts the opening).
MIN_COVER = 0.45
TOPHAT_PX = 41  # wider than the bars at the closest range (~20 px at 1.6 m)
_WIDTH_STEPS = np.arange(1, 81) * 0.5  # px outwards, where the bar's width is read


@dataclass(frozen=True)
class Opening:
    """A triangular hole of the bright regions: its vertices (3, 2) and inner lines."""

    vertices_uv: np.ndarray
    inner: tuple[Line, Line, Line]  # side k runs from vertex k to vertex k + 1
    widths_px: np.ndarray  # (3,) bar width across each side
    area_px: float


def _threshold_masks(image: np.ndarray) -> list[np.ndarray]:
    med = cv2.medianBlur(image, 5)
    otsu, mask = cv2.threshold(med, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    background = float(np.median(med))
    low = background + 0.5 * (otsu - background)
    _, mask_low = cv2.threshold(med, low, 255, cv2.THRESH_BINARY)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (TOPHAT_PX, TOPHAT_PX))
    tophat = cv2.morphologyEx(med, cv2.MORPH_TOPHAT, kernel)
    _, mask_thin = cv2.threshold(tophat, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return [mask, mask_low, mask_thin]


def _side_line(contour: np.ndarray, a: np.ndarray, b: np.ndarray) -> Line | None:
    """The line fitted to the hole's boundary points along the middle of side a → b."""
    d = b - a
    length = float(np.linalg.norm(d))
    if length < 6.0:
        return None
    t = (contour - a) @ d / length**2
    dist = np.abs((contour - a) @ np.array([-d[1], d[0]]) / length)
    pts = contour[(t > 0.15) & (t < 0.85) & (dist < 3.0)]
    if len(pts) < 4:
        return None
    vx, vy, x0, y0 = cv2.fitLine(pts.astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
    return Line.through(np.array([x0, y0], float), np.array([vx, vy], float))


def _bar_width(
    mask: np.ndarray, line: Line, a: np.ndarray, b: np.ndarray, out: np.ndarray
) -> float:
    """Median run of bright pixels outward (``out``) from side a → b, in px."""
    h, w = mask.shape
    s = np.linspace(0.3, 0.7, 7)[:, None]
    p = a + s * (b - a)
    p = p - line.signed_distance(p)[:, None] * line.n  # on the fitted line
    q = p[:, None, :] + _WIDTH_STEPS[None, :, None] * out  # (7, steps, 2)
    x, y = np.rint(q[..., 0]).astype(int), np.rint(q[..., 1]).astype(int)
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    bright = np.zeros(x.shape, bool)
    bright[inside] = mask[y[inside], x[inside]] > 0
    # The run ends at the first dark (or outside) step.
    first_dark = np.where((~bright).any(axis=1), np.argmin(bright, axis=1), bright.shape[1])
    return 0.5 * float(np.sort(first_dark)[len(first_dark) // 2])  # the median of 7


def _intersection(a: Line, b: Line) -> np.ndarray | None:
    det = float(a.n[0] * b.n[1] - a.n[1] * b.n[0])
    if abs(det) < 1e-6:
        return None
    return np.array([(a.c * b.n[1] - b.c * a.n[1]) / det, (a.n[0] * b.c - b.n[0] * a.c) / det])


def _holes(mask: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """(area, boundary points) of the mask's holes of at least ``MIN_HOLE_AREA_PX``.

    The mask is framed by a bright border first: an opening cut by the image's edge (the
    support partly out of view) is a hole of the frame, its cut side along the edge, which
    no triangle of the outline uses. The background, a hole of the frame too, is the image's
    rectangle, whose sides make no triangle."""
    framed = cv2.copyMakeBorder(mask, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=255)
    contours, hierarchy = cv2.findContours(
        framed, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE, offset=(-1, -1)
    )
    if hierarchy is None:
        return []
    out = []
    for c, (_, _, _, parent) in zip(contours, hierarchy[0], strict=True):
        if parent < 0:
            continue  # an outer boundary, not a hole
        area = float(cv2.contourArea(c))
        if area >= MIN_HOLE_AREA_PX:
            out.append((area, c))
    return out


def find_openings(image: np.ndarray) -> list[Opening]:
    """The triangular openings of the bright regions, largest first (see the module doc)."""
    holes = [(area, c, mask) for mask in _threshold_masks(image) for area, c in _holes(mask)]
    holes.sort(key=lambda h: -h[0])
    openings: list[Opening] = []
    kept: list[np.ndarray] = []
    for area, c, mask in holes:
        polygon, cut = _outline(c, mask.shape)
        if not 3 <= len(polygon) - int(cut.sum()) <= MAX_SIDES:
            continue
        found = _openings_of(mask, c.reshape(-1, 2).astype(float), polygon, area, cut)
        # The thresholds often find the same opening: keep one of each.
        new = [o for o in found if all(_apart(o.vertices_uv, v) for v in kept)]
        if not new:
            continue
        openings += new
        kept += [o.vertices_uv for o in new]
        if len({o.area_px for o in openings}) >= MAX_HOLES:
            break
    return openings


def _outline(contour: np.ndarray, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The hole's convex outline as a polygon (m, 2), and which of its sides (side k from
    vertex k to k + 1) run along the frame around the image (``_holes``: an opening cut by
    the image's edge). Those sides are kept as they are and each stretch between them is
    reduced alone, so that the cut's ends stay vertices (reduced with the rest, a short cut
    merges with its neighbours into one vertex, and the sides beside it bend)."""
    hull = cv2.convexHull(contour).reshape(-1, 2)
    eps = 0.04 * cv2.arcLength(hull.reshape(-1, 1, 2), True)
    h, w = shape[:2]
    borders = np.stack(
        [hull[:, 0] <= -1, hull[:, 0] >= w, hull[:, 1] <= -1, hull[:, 1] >= h], axis=1
    )
    # A side is a cut where both its ends lie on the same border line.
    cut_edge = (borders & np.roll(borders, -1, axis=0)).any(axis=1)
    if not cut_edge.any():
        poly = cv2.approxPolyDP(hull.reshape(-1, 1, 2), eps, True).reshape(-1, 2)
        return poly.astype(float), np.zeros(len(poly), bool)
    shift = int(np.flatnonzero(cut_edge)[-1]) + 1  # the last side (n-1 → 0) a cut
    hull, cut_edge = np.roll(hull, -shift, axis=0), np.roll(cut_edge, -shift)
    vertices: list[np.ndarray] = []
    cut: list[bool] = []
    k, n = 0, len(hull)
    while k < n:
        if cut_edge[k]:
            vertices.append(hull[k])
            cut.append(True)
            k += 1
            continue
        e = k
        while not cut_edge[e]:
            e += 1  # stops at n - 1 at the latest
        chain = cv2.approxPolyDP(hull[k : e + 1].reshape(-1, 1, 2), eps, False).reshape(-1, 2)
        vertices += list(chain[:-1])
        cut += [False] * (len(chain) - 1)
        k = e
    return np.array(vertices, float), np.array(cut, bool)


def _apart(a: np.ndarray, b: np.ndarray, tol_px: float = 3.0) -> bool:
    """Whether two triangles differ by more than ``tol_px`` in some vertex (any order)."""
    return bool(np.linalg.norm(a[:, None] - b[None], axis=2).min(axis=1).max() > tol_px)


def _openings_of(
    mask: np.ndarray, contour: np.ndarray, polygon: np.ndarray, area: float, cut: np.ndarray
) -> list[Opening]:
    """The triangles of a hole's outline: three of its sides, none along the image's edge
    (``cut``), whose triangle holds it."""
    m = len(polygon)
    centroid = polygon.mean(axis=0)
    hull_area = float(cv2.contourArea(polygon.astype(np.float32)))
    chords = [Line.through(polygon[k], polygon[(k + 1) % m] - polygon[k]) for k in range(m)]
    sides: dict[int, tuple[Line, float] | None] = {}
    found = []
    for tri in itertools.combinations(np.flatnonzero(~cut).tolist(), 3):
        # First the polygon's own sides (cheap): do they make a triangle that holds it?
        V0 = _triangle([chords[i] for i in tri])
        if V0 is None or not _covers(V0, polygon, hull_area):
            continue
        for i in tri:
            if i not in sides:
                sides[i] = _side(mask, contour, polygon, i, centroid)
        chosen = [sides[i] for i in tri]
        if any(c is None for c in chosen):
            continue
        lines = [c[0] for c in chosen if c is not None]
        wd = np.array([c[1] for c in chosen if c is not None])
        V = _triangle(lines)
        if V is None or np.any(wd < 1.0) or not _covers(V, polygon, hull_area):
            continue
        # Vertex k is where side k - 1 meets side k: side k runs from vertex k to k + 1.
        # One bar may run into the panel's grid in the mask: all bars are alike.
        wd = np.minimum(wd, 1.5 * float(np.median(wd)))
        found.append(Opening(V, (lines[0], lines[1], lines[2]), wd, area))
    return found


def _side(
    mask: np.ndarray, contour: np.ndarray, polygon: np.ndarray, k: int, centroid: np.ndarray
) -> tuple[Line, float] | None:
    """Side k of the outline: the line fitted to the hole's boundary along it, and the bar's
    width beyond it."""
    a, b = polygon[k], polygon[(k + 1) % len(polygon)]
    line = _side_line(contour, a, b)
    if line is None:
        return None
    out = line.n * -np.sign(line.signed_distance(centroid[None])[0])
    return line, _bar_width(mask, line, a, b, out)


def _triangle(lines: list[Line]) -> np.ndarray | None:
    """The vertices (3, 2) of three lines, vertex k where line k - 1 meets line k."""
    verts = [_intersection(lines[k - 1], lines[k]) for k in range(3)]
    if any(v is None for v in verts):
        return None
    return np.array(verts)


def _covers(V: np.ndarray, polygon: np.ndarray, hull_area: float) -> bool:
    """Whether the triangle holds the outline and the outline fills enough of it."""
    (ax, ay), (bx, by) = (V[1] - V[0]).tolist(), (V[2] - V[0]).tolist()
    tri_area = 0.5 * abs(ax * by - ay * bx)
    return tri_area > 0 and hull_area / tri_area >= MIN_COVER and _holds(V, polygon)


def _holds(triangle: np.ndarray, points: np.ndarray, tol_px: float = 3.0) -> bool:
    """Whether every point lies inside the triangle, or within ``tol_px`` of it."""
    a, b, c = triangle, np.roll(triangle, -1, axis=0), np.roll(triangle, -2, axis=0)
    d = b - a
    n = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(
        np.linalg.norm(d, axis=1, keepdims=True), 1e-9
    )
    n *= np.sign(np.einsum("ij,ij->i", n, c - a))[:, None]  # inwards
    dist = np.einsum("kj,pj->kp", n, points) - np.einsum("kj,kj->k", n, a)[:, None]
    return bool(dist.min() >= -tol_px)


def hypotheses(opening: Opening) -> list[dict[str, Line]]:
    """The opening's three labellings (each side as the right edge), longest side first."""
    verts = opening.vertices_uv
    centroid = verts.mean(axis=0)
    lengths = [float(np.linalg.norm(verts[(k + 1) % 3] - verts[k])) for k in range(3)]
    out = []
    for k in sorted(range(3), key=lambda i: -lengths[i]):
        named: dict[str, Line] = {}
        others = [(k + 1) % 3, (k + 2) % 3]
        mids = {i: 0.5 * (verts[i] + verts[(i + 1) % 3]) for i in range(3)}
        upper, lower = sorted(others, key=lambda i: mids[i][1])
        for name, i in (("right", k), ("upper", upper), ("lower", lower)):
            inner = opening.inner[i]
            out_sign = -np.sign(inner.signed_distance(centroid[None])[0])
            named[f"{name}_inner"] = inner
            # n · p = c moved by the width along out_sign · n.
            named[f"{name}_outer"] = Line(inner.n, inner.c + float(out_sign) * opening.widths_px[i])
        out.append(named)
    return out


def refit(opening: Opening, labelled: dict[str, Line], refined: dict[str, Line]) -> Opening:
    """The opening with the lines of one of its labellings (``hypotheses``) re-fitted:
    its inner lines, vertices and bar widths from ``refined`` (the same names)."""
    verts = opening.vertices_uv
    inner = list(opening.inner)
    widths = opening.widths_px.copy()
    for edge in ("right", "upper", "lower"):
        old = labelled[f"{edge}_inner"]
        k = next(i for i in range(3) if opening.inner[i] is old)
        new_inner, new_outer = refined[f"{edge}_inner"], refined[f"{edge}_outer"]
        inner[k] = new_inner
        mid = 0.5 * (verts[k] + verts[(k + 1) % 3])
        widths[k] = abs(float(new_outer.signed_distance(mid[None])[0])) + abs(
            float(new_inner.signed_distance(mid[None])[0])
        )
    vertices = [_intersection(inner[k - 1], inner[k]) for k in range(3)]
    if any(v is None for v in vertices):
        return opening
    return Opening(np.array(vertices), (inner[0], inner[1], inner[2]), widths, opening.area_px)


def reference_points(opening: Opening) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pr1/Pr2 of the opening's hypotheses (``hypotheses``' order), for the paper's
    recognition: the opening's centroid, and a point beyond each side on the panel's side,
    three bar widths out (as the tracked reference points)."""
    verts = opening.vertices_uv
    centroid = verts.mean(axis=0)
    lengths = [float(np.linalg.norm(verts[(k + 1) % 3] - verts[k])) for k in range(3)]
    out = []
    for k in sorted(range(3), key=lambda i: -lengths[i]):
        inner = opening.inner[k]
        mid = 0.5 * (verts[k] + verts[(k + 1) % 3])
        mid = mid - inner.signed_distance(mid[None])[0] * inner.n
        away = -np.sign(inner.signed_distance(centroid[None])[0]) * inner.n
        w = float(opening.widths_px[k])
        out.append((centroid, mid + away * (1.5 + 4.0 * w)))
    return out
