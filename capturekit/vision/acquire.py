"""Autonomous acquisition: the support found anywhere in an image, without the operator's
reference points (``vision.acquisition = "auto"``).

The support is a frame of bright bars around a dark triangular opening. Each image is
median-filtered and thresholded (Otsu, and a lower threshold for a dimly lit support);
every hole of the bright regions whose outline is a triangle is a candidate opening. Its
three sides, fitted to the hole's boundary, are the inner lines; each outer line is its
inner line moved out by the bar's width measured across the bar in the mask. Which side
is the right edge (Q1–Q2, at the panel) is not decided here: each candidate opening gives
three hypotheses, one per side, with the upper and lower edges ordered by image row as in
the paper's recognition. The algorithms refine each hypothesis and keep one only if its
pose passes the model's checks (``algorithms.pose_from_corners``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from capturekit.vision.steps import Line

MIN_HOLE_AREA_PX = 40.0
MAX_HOLES = 3  # per image, largest first (each gives one triangle, or four of a quadrilateral)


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
    return [mask, mask_low]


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
    # The boundary runs on the bar's first pixels: the edge is half a pixel into the hole.
    line = Line.through(np.array([x0, y0], float), np.array([vx, vy], float))
    return line


def _bar_width(
    mask: np.ndarray, line: Line, a: np.ndarray, b: np.ndarray, out: np.ndarray
) -> float:
    """Median run of bright pixels outward (``out``) from side a → b, in px."""
    h, w = mask.shape
    runs = []
    for s in np.linspace(0.3, 0.7, 7):
        p = a + s * (b - a)
        p = p - line.signed_distance(p[None])[0] * line.n  # on the fitted line
        run = 0
        for k in range(1, 80):
            q = p + k * 0.5 * out
            x, y = round(q[0]), round(q[1])
            if not (0 <= x < w and 0 <= y < h) or mask[y, x] == 0:
                break
            run = k
        runs.append(run * 0.5)
    return float(np.median(runs))


def _intersection(a: Line, b: Line) -> np.ndarray | None:
    A = np.vstack([a.n, b.n])
    if abs(float(np.linalg.det(A))) < 1e-6:
        return None
    return np.linalg.solve(A, np.array([a.c, b.c]))


def find_openings(image: np.ndarray) -> list[Opening]:
    """The triangular openings of the bright regions, largest first (see the module doc).

    A hole whose outline has four sides is taken too: where the bus is behind the support's
    apex, the opening is cut by the bus's edge; any three of its sides may be the triangle's.
    """
    openings: list[Opening] = []
    for mask in _threshold_masks(image):
        contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        if hierarchy is None:
            continue
        for c, (_, _, _, parent) in zip(contours, hierarchy[0], strict=True):
            if parent < 0:
                continue  # an outer boundary, not a hole
            area = float(cv2.contourArea(c))
            if area < MIN_HOLE_AREA_PX:
                continue
            approx = cv2.approxPolyDP(c, 0.06 * cv2.arcLength(c, True), True).reshape(-1, 2)
            if len(approx) not in (3, 4) or not cv2.isContourConvex(approx.reshape(-1, 1, 2)):
                continue
            poly_area = float(cv2.contourArea(approx.reshape(-1, 1, 2).astype(np.float32)))
            if poly_area <= 0 or not 0.8 < area / poly_area < 1.2:
                continue
            openings += _openings_of(
                mask, c.reshape(-1, 2).astype(float), approx.astype(float), area
            )
    openings.sort(key=lambda o: -o.area_px)
    # The two thresholds often find the same opening: keep one of each, of the largest holes.
    unique: list[Opening] = []
    areas: list[float] = []
    for o in openings:
        if all(np.abs(o.vertices_uv - u.vertices_uv).max() > 3.0 for u in unique):
            if o.area_px not in areas:
                if len(areas) == MAX_HOLES:
                    continue
                areas.append(o.area_px)
            unique.append(o)
    return unique


def _openings_of(
    mask: np.ndarray, contour: np.ndarray, polygon: np.ndarray, area: float
) -> list[Opening]:
    """The triangles of a hole's outline: itself, or those of three of its four sides."""
    m = len(polygon)
    centroid = polygon.mean(axis=0)
    sides: list[tuple[Line, float]] = []
    for k in range(m):
        a, b = polygon[k], polygon[(k + 1) % m]
        line = _side_line(contour, a, b)
        if line is None:
            return []
        out = line.n * -np.sign(line.signed_distance(centroid[None])[0])
        sides.append((line, _bar_width(mask, line, a, b, out)))
    triples = [(0, 1, 2)] if m == 3 else [tuple(i % 4 for i in range(k, k + 3)) for k in range(4)]
    found = []
    for tri in triples:
        lines = [sides[i][0] for i in tri]
        wd = np.array([sides[i][1] for i in tri])
        if np.any(wd < 1.0):
            continue
        verts = [_intersection(lines[k - 1], lines[k]) for k in range(3)]
        if any(v is None for v in verts):
            continue
        V = np.array(verts)
        # Vertex k is where side k - 1 meets side k: side k runs from vertex k to k + 1.
        # One bar may run into the panel's grid in the mask: all bars are alike.
        wd = np.minimum(wd, 1.5 * float(np.median(wd)))
        found.append(Opening(V, (lines[0], lines[1], lines[2]), wd, area))
    return found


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
