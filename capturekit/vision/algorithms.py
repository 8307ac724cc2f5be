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
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from capturekit.core.calibration import StereoCalibration
from capturekit.core.frames import FloatArray
from capturekit.core.measurement import MeasurementStatus, SupportMeasurement
from capturekit.core.stereo import triangulate
from capturekit.core.target_frames import frames_from_corner_points
from capturekit.errors import CaptureKitError, DegenerateGeometryError, ScenarioError
from capturekit.vision import steps
from capturekit.vision.refine import refine_lines
from capturekit.vision.steps import Line, NotRecognisedError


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


class Algorithm(Protocol):
    """One stereo pair in, one measurement out; may track state between frames."""

    def measure(self, left: np.ndarray, right: np.ndarray) -> SupportMeasurement: ...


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
    return bool(
        np.all(
            (uv[:, 0] > margin)
            & (uv[:, 0] < w - 1 - margin)
            & (uv[:, 1] > margin)
            & (uv[:, 1] < h - 1 - margin)
        )
    )


def pose_from_corners(
    ctx: VisionContext,
    uv_left: np.ndarray,
    uv_right: np.ndarray,
    thickness_correction: bool,
    timer: _Timer,
) -> SupportMeasurement:
    """Triangulation (Eqs. 9–11), frames (Eqs. 18–31) and a geometric sanity check."""
    cal = ctx.calibration
    P = triangulate(cal.C_left, cal.C_right, uv_left, uv_right)
    timer.lap("triangulate")
    try:
        frames = frames_from_corner_points(P)
        if thickness_correction:
            # The cameras see the bars' front faces, half a thickness in front of the centre
            # plane on which P1–P6 are defined: move the points back along the normal.
            n = frames.T_w_from_r2[:3, 0]
            P = P + 0.5 * ctx.bar_thickness_m * n[None, :]
            frames = frames_from_corner_points(P)
    except DegenerateGeometryError as exc:
        return SupportMeasurement(
            MeasurementStatus.DEGENERATE, timings_ms=timer.ms, detail=str(exc)
        )
    # Never a wrong pose: the reconstructed centre triangle must have the support's size.
    Q = frames.centre_triangle_xyz
    Q_true = ctx.centre_triangle_xyz
    sides = np.linalg.norm(Q - np.roll(Q, -1, axis=0), axis=1)
    sides_true = np.linalg.norm(Q_true - np.roll(Q_true, -1, axis=0), axis=1)
    worst = float(np.max(np.abs(sides / sides_true - 1.0)))
    timer.lap("frames")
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
        frames.T_w_from_r2,
        frames.T_w_from_cap,
        uv_left,
        uv_right,
        P,
        timer.ms,
    )


def _reference_points(lines: dict[str, Line], corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pr1 and Pr2 tracked from a frame's result: the centre triangle's centroid, and a point
    beyond the right edge, three bar widths out (on the panel)."""
    q = 0.5 * (corners[0::2] + corners[1::2])
    pr1 = q.mean(axis=0)
    ro, ri = lines["right_outer"], lines["right_inner"]
    mid = 0.5 * (q[0] + q[1])  # on the right bar's centre line
    d_out = float(ro.signed_distance(mid[None])[0])
    width = abs(d_out) + abs(float(ri.signed_distance(mid[None])[0]))
    towards_outer = -np.sign(d_out) * ro.n
    pr2 = mid + towards_outer * (abs(d_out) + 1.5 + 3.0 * width)
    return pr1, pr2


class _Tracked:
    """Shared frame-to-frame bookkeeping: reference points per image, last lines."""

    def __init__(self, ctx: VisionContext):
        self.ctx = ctx
        self.refs = {"left": (ctx.pr1_left, ctx.pr2_left), "right": (ctx.pr1_right, ctx.pr2_right)}
        self.lines: dict[str, dict[str, Line]] | None = None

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

    def measure(self, left: np.ndarray, right: np.ndarray) -> SupportMeasurement:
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
                self.refs[side] = _reference_points(*found[side])
        return result


@register("subpixel")
class SubpixelAlgorithm(_Tracked):
    """Sub-pixel line fitting with tracking: the paper's recognition once, then each line
    re-fitted every frame to gradient peaks around the previous frame's lines (no Hough),
    corners by intersection, Eq. 11 triangulation, and the bars' half thickness corrected
    along the measured normal. Falls back to detection when tracking is lost."""

    HOUGH = PaperAlgorithm.HOUGH  # only to start (and restart) the tracking
    ITERATIONS = 1  # per tracked frame; a fresh detection gets two

    def measure(self, left: np.ndarray, right: np.ndarray) -> SupportMeasurement:
        timer = _Timer()
        ctx = self.ctx
        uv: dict[str, np.ndarray] = {}
        new_lines: dict[str, dict[str, Line]] = {}
        for side, img in (("left", left), ("right", right)):
            try:
                iterations = self.ITERATIONS
                if self.lines is not None:
                    lines = self.lines[side]
                    corners = steps.corner_points(lines)
                else:
                    lines, corners = self.detect(img, side, timer, *self.HOUGH)
                    iterations += 1
                if not _in_image(corners, ctx.width_px, ctx.height_px):
                    self.lines = None
                    return SupportMeasurement(MeasurementStatus.OUT_OF_VIEW, timings_ms=timer.ms)
                img_f = img.astype(np.float32)
                for _ in range(iterations):
                    lines = refine_lines(img_f, lines, corners)
                    corners = steps.corner_points(lines)
                timer.lap("refine")
            except NotRecognisedError as exc:
                self.lines = None
                return SupportMeasurement(
                    MeasurementStatus.NOT_RECOGNISED, timings_ms=timer.ms, detail=f"{side}: {exc}"
                )
            uv[side], new_lines[side] = corners, lines
        if not (
            _in_image(uv["left"], ctx.width_px, ctx.height_px)
            and _in_image(uv["right"], ctx.width_px, ctx.height_px)
        ):
            self.lines = None
            return SupportMeasurement(MeasurementStatus.OUT_OF_VIEW, timings_ms=timer.ms)
        result = pose_from_corners(ctx, uv["left"], uv["right"], True, timer)
        self.lines = new_lines if result.ok else None
        if result.ok:
            for side in ("left", "right"):
                self.refs[side] = _reference_points(new_lines[side], uv[side])
        return result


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
