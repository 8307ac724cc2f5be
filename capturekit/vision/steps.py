"""The paper's image-processing steps (Sections 4.2.2–4.2.4), each its own function.

Lines are kept in normal form: unit normal n and offset c with n · p = c for the points p
(pixel coordinates, x = column, y = row) on the line; Hough's (ρ, θ) is n = (cos θ, sin θ),
c = ρ.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from capturekit.errors import CaptureKitError

LINE_NAMES = (
    "right_outer",
    "right_inner",
    "upper_outer",
    "upper_inner",
    "lower_outer",
    "lower_inner",
)
# Each line runs between two of the corners P1–P6 (0-based indices).
SEGMENTS = {
    "right_outer": (0, 2),
    "right_inner": (1, 3),
    "upper_outer": (0, 4),
    "upper_inner": (1, 5),
    "lower_outer": (2, 4),
    "lower_inner": (3, 5),
}
# Corner k (P1..P6) is the intersection of these two lines (Section 4.2.4).
CORNER_LINES = (
    ("right_outer", "upper_outer"),
    ("right_inner", "upper_inner"),
    ("right_outer", "lower_outer"),
    ("right_inner", "lower_inner"),
    ("upper_outer", "lower_outer"),
    ("upper_inner", "lower_inner"),
)


class NotRecognisedError(CaptureKitError):
    """The support's six lines could not be identified in an image."""


@dataclass(frozen=True)
class Line:
    """n · p = c, |n| = 1."""

    n: np.ndarray
    c: float

    @classmethod
    def from_hough(cls, rho: float, theta: float) -> Line:
        return cls(np.array([np.cos(theta), np.sin(theta)]), float(rho))

    @classmethod
    def through(cls, point: np.ndarray, direction: np.ndarray) -> Line:
        d = direction / np.linalg.norm(direction)
        n = np.array([-d[1], d[0]])
        return cls(n, float(n @ point))

    @property
    def direction(self) -> np.ndarray:
        return np.array([-self.n[1], self.n[0]])

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, float) @ self.n - self.c

    def angle_to(self, other: Line) -> float:
        """Acute angle between the two lines, radians."""
        return float(np.arccos(min(1.0, abs(float(self.n @ other.n)))))


def intersect(a: Line, b: Line) -> np.ndarray:
    """The intersection point of two lines."""
    A = np.vstack([a.n, b.n])
    if abs(np.linalg.det(A)) < 1e-9:
        raise NotRecognisedError("parallel lines have no corner")
    return np.linalg.solve(A, np.array([a.c, b.c]))


def median_filter(image: np.ndarray, ksize: int = 5) -> np.ndarray:
    """Section 4.2.2: median filtering against the sensor noise."""
    return cv2.medianBlur(image, ksize)


def canny(image: np.ndarray, low: float = 40.0, high: float = 100.0) -> np.ndarray:
    """Section 4.2.3: Canny edges (L2 gradient)."""
    return cv2.Canny(image, low, high, L2gradient=True)


def hough_lines(
    edges: np.ndarray,
    rho_px: float = 0.5,
    theta_deg: float = 0.25,
    votes: int = 40,
    max_lines: int = 200,
) -> list[Line]:
    """Section 4.2.4: standard Hough transform; lines in order of votes."""
    found = cv2.HoughLines(edges, rho_px, np.radians(theta_deg), votes)
    if found is None:
        return []
    return [Line.from_hough(float(r), float(t)) for r, t in found[:max_lines, 0]]


def cluster_lines(lines: list[Line], angle_deg: float = 1.5, offset_px: float = 2.5) -> list[Line]:
    """One line per Hough peak: drop weaker lines within the angle and offset of a kept one."""
    kept: list[Line] = []
    tol = np.radians(angle_deg)
    for line in lines:
        duplicate = False
        for k in kept:
            same_dir = float(line.n @ k.n)
            if abs(same_dir) < np.cos(tol):
                continue
            c = line.c if same_dir > 0 else -line.c
            if abs(c - k.c) < offset_px:
                duplicate = True
                break
        if not duplicate:
            kept.append(line)
    return kept


def _edge_support(
    edges: np.ndarray, line: Line, base: Line, side_sign: float, depth: float
) -> float:
    """Fraction of a line's points in the strip 0 < side_sign · d(base) < depth that lie
    within 1 px of an edge pixel."""
    h, w = edges.shape
    d = line.direction
    p0 = line.n * line.c
    t = np.arange(-(h + w), h + w, 1.0)
    pts = p0[None, :] + t[:, None] * d[None, :]
    inside = (pts[:, 0] >= 0) & (pts[:, 0] <= w - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)
    pts = pts[inside]
    d = side_sign * base.signed_distance(pts)
    pts = pts[(d > 0) & (d < depth)]
    if len(pts) < 5:
        return 0.0
    ij = np.rint(pts).astype(int)
    hit = np.zeros(len(ij), bool)
    for dx, dy in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
        x = np.clip(ij[:, 0] + dx, 0, w - 1)
        y = np.clip(ij[:, 1] + dy, 0, h - 1)
        hit |= edges[y, x] > 0
    return float(hit.mean())


def recognise_support(
    lines: list[Line],
    edges: np.ndarray,
    pr1: np.ndarray,
    pr2: np.ndarray,
    min_width_px: float = 2.0,
    max_width_px: float = 60.0,
    min_support: float = 0.35,
) -> dict[str, Line]:
    """The six lines of the support from the reference points (Section 4.2.4).

    Pr1 lies inside the triangle, Pr2 on the panel. The right edge's two lines are the
    nearest to Pr1 that separate it from Pr2; the upper (towards smaller image rows) and
    lower edges' two lines are the nearest to Pr1 above and below it that are not parallel
    to the right edge and have edge pixels on Pr1's side of it. Inner lines are the nearer.
    """
    pr1, pr2 = np.asarray(pr1, float), np.asarray(pr2, float)
    seg = (pr2 - pr1) / max(float(np.linalg.norm(pr2 - pr1)), 1e-9)
    crossing: list[tuple[float, Line]] = []
    for ln in lines:
        d1, d2 = ln.signed_distance(pr1[None])[0], ln.signed_distance(pr2[None])[0]
        # Lines crossing the segment Pr1 → Pr2, not grazing it, in the order met from Pr1.
        if d1 * d2 < 0 and abs(float(ln.n @ seg)) > 0.5:
            crossing.append((d1 / (d1 - d2), ln))
    crossing.sort(key=lambda item: item[0])
    sep = [ln for _, ln in crossing]
    if not sep:
        raise NotRecognisedError("no line separates the reference points")
    right_inner = sep[0]
    d_inner = abs(right_inner.signed_distance(pr1[None])[0])
    right_outer = next(
        (
            ln
            for ln in sep[1:]
            if ln.angle_to(right_inner) < np.radians(4.0)
            and min_width_px <= abs(ln.signed_distance(pr1[None])[0]) - d_inner <= max_width_px
        ),
        None,
    )
    if right_outer is None:
        raise NotRecognisedError("the right edge's outer line was not found")
    pr1_side = float(np.sign(right_inner.signed_distance(pr1[None])[0]))
    # Pr1 is inside the triangle, about a third of the way from the right edge to the apex
    # (it is the centroid by default): the upper and lower edges fill the strip from the
    # right edge to about three times Pr1's distance from it.
    depth = 2.5 * d_inner
    found: dict[str, Line] = {"right_outer": right_outer, "right_inner": right_inner}
    others = [ln for ln in lines if ln.angle_to(right_inner) > np.radians(15.0)]
    for edge, above in (("upper", True), ("lower", False)):
        cands = []
        for ln in others:
            foot = pr1 - ln.signed_distance(pr1[None])[0] * ln.n
            if (foot[1] < pr1[1]) != above:
                continue
            if _edge_support(edges, ln, right_inner, pr1_side, depth) < min_support:
                continue
            cands.append((abs(ln.signed_distance(pr1[None])[0]), ln))
        cands.sort(key=lambda item: item[0])
        if not cands:
            raise NotRecognisedError(f"no {edge} line")
        d0, inner = cands[0]
        outer = next(
            (
                ln
                for d, ln in cands[1:]
                if ln.angle_to(inner) < np.radians(4.0) and min_width_px <= d - d0 <= max_width_px
            ),
            None,
        )
        if outer is None:
            raise NotRecognisedError(f"the {edge} edge's outer line was not found")
        found[f"{edge}_inner"], found[f"{edge}_outer"] = inner, outer
    return found


def corner_points(lines: dict[str, Line]) -> np.ndarray:
    """P1–P6 (6, 2) as the intersections of the six lines."""
    return np.array([intersect(lines[a], lines[b]) for a, b in CORNER_LINES])


# The two lines of each corner as indices into LINE_NAMES, for the array form below.
_CORNER_A = np.array([LINE_NAMES.index(a) for a, _ in CORNER_LINES])
_CORNER_B = np.array([LINE_NAMES.index(b) for _, b in CORNER_LINES])


def line_arrays(lines: dict[str, Line]) -> tuple[np.ndarray, np.ndarray]:
    """The six lines in array form: normals (6, 2) and offsets (6,), in LINE_NAMES order."""
    return (
        np.array([lines[name].n for name in LINE_NAMES], dtype=float),
        np.array([lines[name].c for name in LINE_NAMES], dtype=float),
    )


def lines_from_arrays(normals: np.ndarray, offsets: np.ndarray) -> dict[str, Line]:
    """The inverse of ``line_arrays``."""
    return {name: Line(normals[i], float(offsets[i])) for i, name in enumerate(LINE_NAMES)}


def intersect_arrays(normals: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P1–P6 of lines in array form, and which of them are intersections of parallel lines.

    ``normals`` (..., 6, 2) and ``offsets`` (..., 6) hold one or more sets of the six lines
    (``line_arrays``); returns the corners (..., 6, 2), NaN where ``parallel`` (..., 6).
    The tracker's fast path for ``corner_points``: the 2×2 systems n_a · p = c_a,
    n_b · p = c_b all solved at once by Cramer's rule instead of one ``np.linalg.solve``
    each, with the same determinant test. The support's lines meet at large angles
    (well-conditioned systems), so the corners agree with ``corner_points`` to rounding.
    """
    na, nb = normals[..., _CORNER_A, :], normals[..., _CORNER_B, :]
    ca, cb = offsets[..., _CORNER_A], offsets[..., _CORNER_B]
    det = na[..., 0] * nb[..., 1] - na[..., 1] * nb[..., 0]
    parallel = np.abs(det) < 1e-9
    det = np.where(parallel, np.nan, det)
    out = np.empty(na.shape)
    out[..., 0] = (ca * nb[..., 1] - cb * na[..., 1]) / det
    out[..., 1] = (na[..., 0] * cb - nb[..., 0] * ca) / det
    return out, parallel


def corner_points_from_arrays(normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """``corner_points`` of the lines in array form (``intersect_arrays``)."""
    corners, parallel = intersect_arrays(normals, offsets)
    if parallel.any():
        raise NotRecognisedError("parallel lines have no corner")
    return corners
