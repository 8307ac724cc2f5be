"""Pose-extraction algorithms behind one interface, and their registry.

An algorithm turns a stereo pair into a ``SupportMeasurement``. It is created once per
image sequence (``make(context)``) and may keep state from frame to frame (tracking). The
registry holds the built-in ones; users add theirs with ``register`` in their own code, or
name a class as ``--algorithm package.module:ClassName`` without editing capturekit.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.camera.measurement import MeasurementStatus, SupportMeasurement
from capturekit.core.camera.stereo import triangulate
from capturekit.core.spatial.frames import FloatArray
from capturekit.core.target.support import frames_from_corner_points
from capturekit.errors import CaptureKitError, DegenerateGeometryError, ScenarioError
from capturekit.vision import steps
from capturekit.vision.refine import check_edge_points, refine_line_arrays
from capturekit.vision.steps import Line, NotRecognisedError
from capturekit.vision.walls import Illumination, front_face_offsets


@dataclass(frozen=True)
class VisionContext:
    """What an algorithm knows before the first frame."""

    calibration: StereoCalibration
    width_px: int
    height_px: int
    # Operator's reference points (Section 4.2.4), left and right image: Pr1 inside the
    # triangle, Pr2 on the panel.
    pr1_left: FloatArray
    pr2_left: FloatArray
    pr1_right: FloatArray
    pr2_right: FloatArray
    bar_thickness_m: float
    centre_triangle_xyz: FloatArray  # Q1, Q2, Q3 in the target body frame (size check)
    # |P1P2|, |P3P4|, |P5P6|: the outer-to-inner corner distances of the true frame (check).
    corner_pair_distances_m: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    # The lighting the chaser knows at the first frame (None: no side-wall correction).
    illumination: Illumination | None = None


@dataclass(frozen=True)
class FrameInfo:
    """What the chaser knows at an image's time besides the images: the Sun's direction in
    Σ_R1 (from its attitude determination and the ephemeris)."""

    sun_direction_r1: FloatArray | None = None


class Algorithm(Protocol):
    """One stereo pair in, one measurement out; may track state between frames."""

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> SupportMeasurement: ...


AlgorithmFactory = Callable[[VisionContext], Algorithm]
REGISTRY: dict[str, AlgorithmFactory] = {}


def register(name: str) -> Callable[[AlgorithmFactory], AlgorithmFactory]:
    """Class decorator: make an algorithm available as ``--algorithm name``."""

    def deco(factory: AlgorithmFactory) -> AlgorithmFactory:
        REGISTRY[name] = factory
        return factory

    return deco


def get_algorithm(name: str) -> AlgorithmFactory:
    """A registered algorithm, or ``module:Class`` imported from the user's code."""
    if name in REGISTRY:
        return REGISTRY[name]
    if ":" in name:
        module, _, attr = name.partition(":")
        try:
            factory = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise ScenarioError(f"--algorithm {name}: cannot import ({exc})") from None
        return factory
    raise ScenarioError(f"--algorithm {name}: unknown (registered: {', '.join(sorted(REGISTRY))})")


class _Timer:
    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, step: str) -> None:
        now = time.perf_counter()
        self.ms[step] = self.ms.get(step, 0.0) + (now - self._t) * 1e3
        self._t = now


def _in_image(uv: np.ndarray, w: int, h: int, margin: float = 2.0) -> bool:
    """All points more than ``margin`` px inside the image (False if any is NaN)."""
    # Bounds of the (6, 2) points against the limits: the same test as comparing every
    # point, in four scalar comparisons (a NaN makes min and max NaN, and fails them).
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    return bool(
        lo[0] > margin and hi[0] < w - 1 - margin and lo[1] > margin and hi[1] < h - 1 - margin
    )


_NEXT_VERTEX = [1, 2, 0]  # np.roll(Q, -1, axis=0) as an index


def pose_from_corners(
    ctx: VisionContext,
    uv_left: np.ndarray,
    uv_right: np.ndarray,
    thickness_correction: bool,
    timer: _Timer,
    check_bar_widths: bool = False,
    inner_only: bool = False,
) -> SupportMeasurement:
    """Triangulation (Eqs. 9–11), frames (Eqs. 18–31) and geometric sanity checks: the
    centre triangle's size always; the bars' widths (outer and inner corners as far apart as
    on the true frame, within 50 %) on request — the paper's method as published has only
    the first, and its Hough lines miss the second often (docs/vision.md).

    ``inner_only``: the outer corners are outside the images (close range); they are
    rebuilt from the inner triangle and the support's known bar width.
    """
    cal = ctx.calibration
    P = triangulate(cal.C_left, cal.C_right, uv_left, uv_right)
    if inner_only:
        P = outer_from_inner(P, ctx.corner_pair_distances_m)
    timer.lap("triangulate")
    try:
        frames = frames_from_corner_points(P)
        if thickness_correction:
            # The cameras see the bars' front faces, half a thickness in front of the centre
            # plane on which P1–P6 are defined: move the points back along the normal.
            shift = 0.5 * ctx.bar_thickness_m * frames.T_points_from_r2[:3, 0]
            P = P + shift[None, :]
            # One shift of all six points moves both frames by it and turns neither: the
            # frames of the moved points, without computing Eqs. 18–31 again.
            frames = frames.translated(shift)
    except DegenerateGeometryError as exc:
        return SupportMeasurement(
            MeasurementStatus.DEGENERATE, timings_ms=timer.ms, detail=str(exc)
        )
    # Never a wrong pose: the reconstructed centre triangle must have the support's size.
    Q = frames.centre_triangle_xyz
    Q_true = ctx.centre_triangle_xyz
    sides = np.linalg.norm(Q - Q[_NEXT_VERTEX], axis=1)
    sides_true = np.linalg.norm(Q_true - Q_true[_NEXT_VERTEX], axis=1)
    worst = float(np.max(np.abs(sides / sides_true - 1.0)))
    # … and its bars their width: outer and inner corners as far apart as on the frame.
    pairs = np.linalg.norm(P[0::2] - P[1::2], axis=1)
    pair_error = np.abs(pairs / ctx.corner_pair_distances_m - 1.0)
    worst_pair = float(np.max(pair_error)) if np.isfinite(pair_error).all() else 0.0
    timer.lap("frames")
    if check_bar_widths and worst_pair > 0.5:
        return SupportMeasurement(
            MeasurementStatus.DEGENERATE,
            corners_left_uv=uv_left,
            corners_right_uv=uv_right,
            timings_ms=timer.ms,
            detail=f"bar widths off by {worst_pair:.0%}",
        )
    if worst > 0.1:
        return SupportMeasurement(
            MeasurementStatus.DEGENERATE,
            corners_left_uv=uv_left,
            corners_right_uv=uv_right,
            timings_ms=timer.ms,
            detail=f"triangle sides off by {worst:.0%}",
        )
    return SupportMeasurement(
        MeasurementStatus.OK,
        frames.T_points_from_r2,
        frames.T_points_from_cap,
        uv_left,
        uv_right,
        P,
        timer.ms,
    )


_OUTER_LINES = np.array([name.endswith("outer") for name in steps.LINE_NAMES])


def outer_from_inner(P: np.ndarray, pair_distances_m: np.ndarray) -> np.ndarray:
    """P1–P6 with the outer corners P1, P3, P5 rebuilt from the inner ones P2, P4, P6.

    The inner, centre-line and outer triangles of a frame of bars of constant width are
    parallel offsets of one another: each outer corner lies on the inner triangle's outward
    angle bisector, at the known outer-to-inner distance w / sin(α/2).
    """
    inner = P[1::2]
    out = P.copy()
    for k in range(3):
        e1 = inner[(k + 1) % 3] - inner[k]
        e2 = inner[(k + 2) % 3] - inner[k]
        bisector = e1 / np.linalg.norm(e1) + e2 / np.linalg.norm(e2)
        out[2 * k] = inner[k] - pair_distances_m[k] * bisector / np.linalg.norm(bisector)
    return out


def _reference_points(ro: Line, ri: Line, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pr1 and Pr2 tracked from a frame's result: the centre triangle's centroid, and a point
    beyond the right edge (outer line ``ro``, inner ``ri``), three bar widths out (on the
    panel)."""
    q = 0.5 * (corners[0::2] + corners[1::2])
    pr1 = q.mean(axis=0)
    mid = 0.5 * (q[0] + q[1])  # on the right bar's centre line
    d_out = float(ro.signed_distance(mid[None])[0])
    width = abs(d_out) + abs(float(ri.signed_distance(mid[None])[0]))
    towards_outer = -np.sign(d_out) * ro.n
    pr2 = mid + towards_outer * (abs(d_out) + 1.5 + 3.0 * width)
    return pr1, pr2


class _Tracked:
    """Shared frame-to-frame bookkeeping: reference points per image."""

    def __init__(self, ctx: VisionContext):
        self.ctx = ctx
        self.refs = {"left": (ctx.pr1_left, ctx.pr2_left), "right": (ctx.pr1_right, ctx.pr2_right)}

    def detect(
        self, image: np.ndarray, side: str, timer: _Timer, rho_px: float, theta_deg: float
    ) -> tuple[dict[str, Line], np.ndarray]:
        """The paper's chain on one image: median, Canny, Hough, recognition, corners."""
        med = steps.median_filter(image)
        timer.lap("median")
        edges = steps.canny(med)
        timer.lap("canny")
        lines = steps.cluster_lines(steps.hough_lines(edges, rho_px, theta_deg))
        timer.lap("hough")
        pr1, pr2 = self.refs[side]
        found = steps.recognise_support(lines, edges, pr1, pr2)
        corners = steps.corner_points(found)
        timer.lap("recognise")
        return found, corners


@register("paper")
class PaperAlgorithm(_Tracked):
    """The paper's method (Sections 4.2.2–4.2.5): median filter, Canny, full-frame Hough
    (0.5 px, 0.25° bins), recognition from Pr1/Pr2 tracked frame to frame, corners as line
    intersections, Eq. 11 triangulation, Eqs. 18–31."""

    HOUGH = (0.5, 0.25)  # ρ bin (px), θ bin (°): NOTES.md, near the paper's accuracy

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> SupportMeasurement:
        timer = _Timer()
        ctx = self.ctx
        found: dict[str, tuple[dict[str, Line], np.ndarray]] = {}
        for side, img in (("left", left), ("right", right)):
            try:
                found[side] = self.detect(img, side, timer, *self.HOUGH)
            except NotRecognisedError as exc:
                return SupportMeasurement(
                    MeasurementStatus.NOT_RECOGNISED, timings_ms=timer.ms, detail=f"{side}: {exc}"
                )
        uv_l, uv_r = found["left"][1], found["right"][1]
        if not (
            _in_image(uv_l, ctx.width_px, ctx.height_px)
            and _in_image(uv_r, ctx.width_px, ctx.height_px)
        ):
            return SupportMeasurement(MeasurementStatus.OUT_OF_VIEW, timings_ms=timer.ms)
        result = pose_from_corners(ctx, uv_l, uv_r, False, timer)
        if result.ok:
            for side in ("left", "right"):
                lines, corners = found[side]
                self.refs[side] = _reference_points(
                    lines["right_outer"], lines["right_inner"], corners
                )
        return result


_SIDES = ("left", "right")


@dataclass(frozen=True)
class _LineTracks:
    """The six lines of K images in array form (``steps.line_arrays``) and their corners."""

    normals: np.ndarray  # (K, 6, 2)
    offsets: np.ndarray  # (K, 6)
    corners: np.ndarray  # (K, 6, 2): P1–P6 of the lines (steps.intersect_arrays)


@register("subpixel")
class SubpixelAlgorithm(_Tracked):
    """Sub-pixel line fitting with tracking: the paper's recognition once, then each line
    re-fitted every frame to gradient peaks around the previous frame's lines (no Hough),
    corners by intersection, Eq. 11 triangulation, and the bars' half thickness corrected
    along the measured normal. Falls back to detection when tracking is lost."""

    HOUGH = PaperAlgorithm.HOUGH  # only to start (and restart) the tracking
    ITERATIONS = 1  # per tracked frame; a fresh detection gets two

    def __init__(self, ctx: VisionContext):
        super().__init__(ctx)
        self.tracks: _LineTracks | None = None  # the last frame's lines, left and right

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> SupportMeasurement:
        timer = _Timer()
        ctx = self.ctx
        if self.tracks is None:
            found = self._start((left, right), timer)
        else:
            # Both images' lines in one batch, as cheap as one image's. Each image's lines
            # are checked as if one image after the other was refined (the same outcome and
            # message), and the last frame's corners need no new check: they passed
            # _in_image at its end.
            found = self._refine((left, right), self.tracks, _SIDES, self.ITERATIONS, timer)
        if isinstance(found, SupportMeasurement):
            self.tracks = None
            return found
        uv_l, uv_r = found.corners
        w, h = ctx.width_px, ctx.height_px
        if not (_in_image(uv_l[1::2], w, h) and _in_image(uv_r[1::2], w, h)):
            self.tracks = None
            return SupportMeasurement(MeasurementStatus.OUT_OF_VIEW, timings_ms=timer.ms)
        # At close range the outer corners leave the images while the inner triangle stays.
        inner_only = not (_in_image(uv_l, w, h) and _in_image(uv_r, w, h))
        light = ctx.illumination
        if light is not None and info is not None and info.sun_direction_r1 is not None:
            light = replace(light, sun_direction_r1=np.asarray(info.sun_direction_r1, float))
        if light is not None:
            uv_l, uv_r = self._front_face_corners(found, light)
            timer.lap("walls")
        result = pose_from_corners(
            ctx, uv_l, uv_r, True, timer, check_bar_widths=True, inner_only=inner_only
        )
        self.tracks = found if result.ok else None
        if result.ok:
            n, c = found.normals, found.offsets
            for k, side in enumerate(_SIDES):
                # LINE_NAMES[0] and [1]: the right edge's outer and inner lines.
                ro, ri = Line(n[k, 0], float(c[k, 0])), Line(n[k, 1], float(c[k, 1]))
                self.refs[side] = _reference_points(ro, ri, found.corners[k])
        return result

    def _front_face_corners(
        self, found: _LineTracks, light: Illumination
    ) -> tuple[np.ndarray, np.ndarray]:
        """Corners of the front faces' edges: each measured line moved by its visible side
        wall (``vision.walls``), the walls placed from a first triangulation."""
        cal, t = self.ctx.calibration, self.ctx.bar_thickness_m
        P_seen = triangulate(cal.C_left, cal.C_right, found.corners[0], found.corners[1])
        try:
            normal = frames_from_corner_points(P_seen).T_points_from_r2[:3, 0]
        except DegenerateGeometryError:
            return found.corners[0], found.corners[1]
        offsets = np.stack(
            [
                front_face_offsets(
                    found.normals[k], found.offsets[k], C, P_seen, normal, t, T_cam[:3, 3], light
                )
                for k, (C, T_cam) in enumerate(
                    ((cal.C_left, cal.T_r1_from_left), (cal.C_right, cal.T_r1_from_right))
                )
            ]
        )
        corners, _parallel = steps.intersect_arrays(found.normals, offsets)
        return corners[0], corners[1]

    def _start(
        self, images: tuple[np.ndarray, np.ndarray], timer: _Timer
    ) -> _LineTracks | SupportMeasurement:
        """The paper's detection and two refinements, one image after the other."""
        ctx = self.ctx
        tracks: list[_LineTracks] = []
        for side, img in zip(_SIDES, images, strict=True):
            try:
                lines, corners = self.detect(img, side, timer, *self.HOUGH)
            except NotRecognisedError as exc:
                return SupportMeasurement(
                    MeasurementStatus.NOT_RECOGNISED, timings_ms=timer.ms, detail=f"{side}: {exc}"
                )
            if not _in_image(corners, ctx.width_px, ctx.height_px):
                return SupportMeasurement(MeasurementStatus.OUT_OF_VIEW, timings_ms=timer.ms)
            n, c = steps.line_arrays(lines)
            one = _LineTracks(n[None], c[None], corners[None])
            refined = self._refine((img,), one, (side,), self.ITERATIONS + 1, timer)
            if isinstance(refined, SupportMeasurement):
                return refined
            tracks.append(refined)
        return _LineTracks(
            np.concatenate([t.normals for t in tracks]),
            np.concatenate([t.offsets for t in tracks]),
            np.concatenate([t.corners for t in tracks]),
        )

    @staticmethod
    def _refine(
        images: tuple[np.ndarray, ...],
        tracks: _LineTracks,
        sides: tuple[str, ...],
        iterations: int,
        timer: _Timer,
    ) -> _LineTracks | SupportMeasurement:
        """Refine the lines of each image ``iterations`` times, and intersect them."""
        n, c, corners = tracks.normals, tracks.offsets, tracks.corners
        for _ in range(iterations):
            n_prev, c_prev = n, c
            n, c, count = refine_line_arrays(images, n, c, corners)
            # Close in, an outer line runs mostly outside the image: it keeps its last fit
            # (only the inner triangle is then used, see outer_from_inner).
            coast = (count < 6) & _OUTER_LINES[None, :]
            if coast.any():
                n, c, count = n.copy(), c.copy(), count.copy()
                n[coast], c[coast], count[coast] = n_prev[coast], c_prev[coast], 6
            corners, parallel = steps.intersect_arrays(n, c)
            for k, side in enumerate(sides):
                try:
                    check_edge_points(count[k])
                    if parallel[k].any():
                        raise NotRecognisedError("parallel lines have no corner")
                except NotRecognisedError as exc:
                    return SupportMeasurement(
                        MeasurementStatus.NOT_RECOGNISED,
                        timings_ms=timer.ms,
                        detail=f"{side}: {exc}",
                    )
        timer.lap("refine")
        return _LineTracks(n, c, corners)


def available() -> list[str]:
    return sorted(REGISTRY)


__all__ = [
    "REGISTRY",
    "Algorithm",
    "CaptureKitError",
    "VisionContext",
    "available",
    "get_algorithm",
    "register",
]
