"""Pose-extraction algorithms behind one interface, and their registry.

An algorithm turns a stereo pair into a ``SupportMeasurement``. It is created once per
image sequence (``make(context)``) and may keep state from frame to frame (tracking). The
registry holds the built-in ones; users add theirs with ``register`` in their own code, or
name a class as ``--algorithm package.module:ClassName`` without editing capturekit.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from capturekit.core.camera.measurement import MeasurementStatus, PoseNoise, SupportMeasurement
from capturekit.core.camera.stereo import triangulate
from capturekit.core.config.sensing import Acquisition
from capturekit.core.target.support import frames_from_corner_points
from capturekit.errors import CaptureKitError, DegenerateGeometryError, ScenarioError
from capturekit.vision import acquire, steps
from capturekit.vision.interface import Algorithm, FrameInfo, VisionContext
from capturekit.vision.pose import NEXT_VERTEX, Timer, in_image, pose_from_corners
from capturekit.vision.refine import check_edge_points, refine_line_arrays
from capturekit.vision.steps import Line, NotRecognisedError
from capturekit.vision.walls import Illumination, front_face_offsets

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
    from capturekit.vision.plugins import feature_algorithm_refusal, load_algorithm_plugins

    load_algorithm_plugins()  # the entry points of other packages (vision.plugins)
    feature_algorithm_refusal(name)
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


_OUTER_LINES = np.array([name.endswith("outer") for name in steps.LINE_NAMES])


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


_SIDES = ("left", "right")


class _Tracked:
    """Shared frame-to-frame bookkeeping: reference points per image (None: not known,
    the automatic acquisition finds the support)."""

    def __init__(self, ctx: VisionContext):
        self.ctx = ctx
        self.refs: dict[str, tuple[np.ndarray, np.ndarray] | None] = (
            {"left": None, "right": None}
            if ctx.acquisition is Acquisition.AUTO
            else {"left": (ctx.pr1_left, ctx.pr2_left), "right": (ctx.pr1_right, ctx.pr2_right)}
        )

    @staticmethod
    def hough(
        image: np.ndarray, timer: Timer, rho_px: float, theta_deg: float
    ) -> tuple[list[Line], np.ndarray]:
        """The paper's chain up to the lines: median, Canny, Hough (and clustering)."""
        med = steps.median_filter(image)
        timer.lap("median")
        edges = steps.canny(med)
        timer.lap("canny")
        lines = steps.cluster_lines(steps.hough_lines(edges, rho_px, theta_deg))
        timer.lap("hough")
        return lines, edges

    def detect(
        self, image: np.ndarray, side: str, timer: Timer, rho_px: float, theta_deg: float
    ) -> tuple[dict[str, Line], np.ndarray]:
        """The paper's chain on one image: median, Canny, Hough, recognition, corners."""
        lines, edges = self.hough(image, timer, rho_px, theta_deg)
        refs = self.refs[side]
        if refs is None:
            raise NotRecognisedError("no reference points")
        found = steps.recognise_support(lines, edges, *refs)
        corners = steps.corner_points(found)
        timer.lap("recognise")
        return found, corners


def _best(results: list[SupportMeasurement]) -> int | None:
    """The index of the ok result nearest the model (None: no ok one)."""
    ok = [
        (m.residual_px if np.isfinite(m.residual_px) else 0.0, k)
        for k, m in enumerate(results)
        if m.ok
    ]
    return min(ok)[1] if ok else None


@register("paper")
class PaperAlgorithm(_Tracked):
    """The paper's method (Sections 4.2.2–4.2.5): median filter, Canny, full-frame Hough
    (0.5 px, 0.25° bins), recognition from Pr1/Pr2 tracked frame to frame, corners as line
    intersections, Eq. 11 triangulation, Eqs. 18–31."""

    HOUGH = (0.5, 0.25)  # ρ bin (px), θ bin (°): NOTES.md, near the paper's accuracy
    # The model check, as a fraction of the bar width in px (pose_from_corners): on the
    # recorded approach the Hough corners lie a median 4 px (about 0.25 of it) from the
    # model's (no side-wall model); its gross errors (≥ 40 px, ~0.1 m) are what this stops.
    MAX_RESIDUAL = 0.3
    # Fitted to the viewpoint sweep (500 viewpoints, seed 2010, auto acquisition).
    POSE_NOISE: PoseNoise | None = PoseNoise(4e-3, 0.0, 2e-3, 5e-4, (0.3, 1.2, 1.0))

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> SupportMeasurement:
        timer = Timer()
        images = {"left": left, "right": right}
        houghs = {side: self.hough(images[side], timer, *self.HOUGH) for side in _SIDES}
        if self.refs["left"] is not None and self.refs["right"] is not None:
            # The paper's tracking of Pr1/Pr2 from the last ok frame, also after a loss
            # (a search of the whole images on every lost frame would cost ~6× its time).
            return self._from_refs(houghs, timer)
        # No reference points yet: the support is looked for in the whole images.
        return self._acquire(images, houghs, timer)

    def _acquire(
        self,
        images: dict[str, np.ndarray],
        houghs: dict[str, tuple[list[Line], np.ndarray]],
        timer: Timer,
    ) -> SupportMeasurement:
        """Automatic acquisition: every opening's hypotheses recognised from the Hough lines
        in each image, every left/right pair checked against the model, the best kept."""
        ctx = self.ctx
        per_side: list[list[tuple[dict[str, Line], np.ndarray]]] = []
        for side in _SIDES:
            lines, edges = houghs[side]
            cands = []
            for opening in acquire.find_openings(images[side]):
                for pr1, pr2 in acquire.reference_points(opening):
                    try:
                        found = steps.recognise_support(lines, edges, pr1, pr2)
                        corners = steps.corner_points(found)
                    except NotRecognisedError:
                        continue
                    if in_image(corners, ctx.width_px, ctx.height_px):
                        cands.append((found, corners))
            timer.lap("acquire")
            if not cands:
                return SupportMeasurement(
                    MeasurementStatus.NOT_RECOGNISED,
                    timings_ms=timer.ms,
                    detail=f"{side}: no support hypothesis",
                )
            per_side.append(cands)
        pairs = [(a, b) for a in per_side[0] for b in per_side[1]]
        results = [
            pose_from_corners(
                ctx, a[1], b[1], False, timer, max_residual=self.MAX_RESIDUAL, noise=self.POSE_NOISE
            )
            for a, b in pairs
        ]
        k = _best(results)
        if k is None:
            return SupportMeasurement(
                MeasurementStatus.DEGENERATE,
                timings_ms=timer.ms,
                detail=f"none of {len(pairs)} hypotheses passed the model checks",
            )
        for side, (found, corners) in zip(_SIDES, pairs[k], strict=True):
            self.refs[side] = _reference_points(found["right_outer"], found["right_inner"], corners)
        return results[k]

    def _from_refs(
        self, houghs: dict[str, tuple[list[Line], np.ndarray]], timer: Timer
    ) -> SupportMeasurement:
        """The paper's recognition from the reference points (the operator's, or tracked)."""
        ctx = self.ctx
        found: dict[str, tuple[dict[str, Line], np.ndarray]] = {}
        for side in _SIDES:
            refs = self.refs[side]
            assert refs is not None
            try:
                lines = steps.recognise_support(*houghs[side], *refs)
                found[side] = (lines, steps.corner_points(lines))
            except NotRecognisedError as exc:
                timer.lap("recognise")
                return SupportMeasurement(
                    MeasurementStatus.NOT_RECOGNISED, timings_ms=timer.ms, detail=f"{side}: {exc}"
                )
        timer.lap("recognise")
        uv_l, uv_r = found["left"][1], found["right"][1]
        if not (
            in_image(uv_l, ctx.width_px, ctx.height_px)
            and in_image(uv_r, ctx.width_px, ctx.height_px)
        ):
            return SupportMeasurement(MeasurementStatus.OUT_OF_VIEW, timings_ms=timer.ms)
        result = pose_from_corners(
            ctx, uv_l, uv_r, False, timer, max_residual=self.MAX_RESIDUAL, noise=self.POSE_NOISE
        )
        if result.ok:
            for side in _SIDES:
                lines, corners = found[side]
                self.refs[side] = _reference_points(
                    lines["right_outer"], lines["right_inner"], corners
                )
        return result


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
    # The model check of every fit, as a fraction of the bar width in px: on the recorded
    # approach (301 pairs, 4.6 → 1.56 m) the largest residual is 1.2 px (17–50 px bars).
    MAX_RESIDUAL = 0.1
    # Fitted to the viewpoint sweep (500 viewpoints, seed 2010, auto acquisition): depth
    # RMS 1.9–8.7 mm from 2 to 7.3 m, lateral 0.4–0.6 mm, attitude per axis ≈ 0.05–0.2° × R.
    POSE_NOISE: PoseNoise | None = PoseNoise(8e-4, 1e-4, 4e-4, 5e-5, (0.06, 0.2, 0.2))
    ITERATIONS = 1  # per tracked frame; a fresh detection gets two

    def __init__(self, ctx: VisionContext):
        super().__init__(ctx)
        self.tracks: _LineTracks | None = None  # the last frame's lines, left and right

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> SupportMeasurement:
        timer = Timer()
        if self.tracks is None:
            if self.ctx.acquisition is Acquisition.AUTO:
                return self._acquire((left, right), info, timer)
            found = self._start((left, right), timer)
        else:
            # Both images' lines in one batch, as cheap as one image's. Each image's lines
            # are checked as if one image after the other was refined (the same outcome and
            # message), and the last frame's corners need no new check: they passed
            # in_image at its end.
            found = self._refine((left, right), self.tracks, _SIDES, self.ITERATIONS, timer)
        if isinstance(found, SupportMeasurement):
            self.tracks = None
            return found
        result = self._finish(found, info, timer)
        self._keep(found, result)
        return result

    def _keep(self, found: _LineTracks, result: SupportMeasurement) -> None:
        """Track from a frame's lines when its result is ok, else start again."""
        self.tracks = found if result.ok else None
        if result.ok:
            n, c = found.normals, found.offsets
            for k, side in enumerate(_SIDES):
                # LINE_NAMES[0] and [1]: the right edge's outer and inner lines.
                ro, ri = Line(n[k, 0], float(c[k, 0])), Line(n[k, 1], float(c[k, 1]))
                self.refs[side] = _reference_points(ro, ri, found.corners[k])

    def _finish(
        self, found: _LineTracks, info: FrameInfo | None, timer: Timer
    ) -> SupportMeasurement:
        """The pose of a stereo pair's refined lines, and its checks."""
        ctx = self.ctx
        uv_l, uv_r = found.corners
        w, h = ctx.width_px, ctx.height_px
        if not (in_image(uv_l[1::2], w, h) and in_image(uv_r[1::2], w, h)):
            return SupportMeasurement(MeasurementStatus.OUT_OF_VIEW, timings_ms=timer.ms)
        # At close range the outer corners leave the images while the inner triangle stays.
        inner_only = not (in_image(uv_l, w, h) and in_image(uv_r, w, h))
        light = ctx.illumination
        if light is not None and info is not None and info.sun_direction_r1 is not None:
            light = replace(light, sun_direction_r1=np.asarray(info.sun_direction_r1, float))
        if light is not None:
            uv_l, uv_r = self._front_face_corners(found, light)
            timer.lap("walls")
        return pose_from_corners(
            ctx,
            uv_l,
            uv_r,
            True,
            timer,
            check_bar_widths=True,
            inner_only=inner_only,
            max_residual=self.MAX_RESIDUAL,
            noise=self.POSE_NOISE,
        )

    def _acquire(
        self, images: tuple[np.ndarray, np.ndarray], info: FrameInfo | None, timer: Timer
    ) -> SupportMeasurement:
        """Automatic acquisition: each opening's hypotheses refined in each image (no
        Hough), every left/right pair's pose checked against the model, the best kept."""
        ctx = self.ctx
        per_side: list[list[_LineTracks]] = []
        for side, img in zip(_SIDES, images, strict=True):
            cands = []
            for opening in acquire.find_openings(img):
                for lines in acquire.hypotheses(opening):
                    n, c = steps.line_arrays(lines)
                    corners, parallel = steps.intersect_arrays(n[None], c[None])
                    if parallel.any() or not in_image(corners[0], ctx.width_px, ctx.height_px):
                        continue
                    one = _LineTracks(n[None], c[None], corners)
                    refined = self._refine((img,), one, (side,), self.ITERATIONS + 1, timer)
                    if isinstance(refined, _LineTracks) and in_image(
                        refined.corners[0], ctx.width_px, ctx.height_px
                    ):
                        cands.append(refined)
            timer.lap("acquire")
            if not cands:
                self.tracks = None
                return SupportMeasurement(
                    MeasurementStatus.NOT_RECOGNISED,
                    timings_ms=timer.ms,
                    detail=f"{side}: no support hypothesis",
                )
            per_side.append(cands)
        pairs = [
            _LineTracks(
                np.concatenate([a.normals, b.normals]),
                np.concatenate([a.offsets, b.offsets]),
                np.concatenate([a.corners, b.corners]),
            )
            for a, b in _plausible_pairs(ctx, per_side[0], per_side[1])
        ]
        results = [self._finish(found, info, timer) for found in pairs]
        k = _best(results)
        if k is None:
            self.tracks = None
            return SupportMeasurement(
                MeasurementStatus.DEGENERATE,
                timings_ms=timer.ms,
                detail=f"none of {len(pairs)} hypotheses passed the model checks",
            )
        self._keep(pairs[k], results[k])
        return results[k]

    def _front_face_corners(
        self, found: _LineTracks, light: Illumination
    ) -> tuple[np.ndarray, np.ndarray]:
        """Corners of the front faces' edges: each measured line moved by its visible side
        wall (``vision.walls``), the walls placed from a first triangulation."""
        cal, t = self.ctx.calibration, self.ctx.bar_thickness_m
        try:
            P_seen = triangulate(cal.C_left, cal.C_right, found.corners[0], found.corners[1])
            normal = frames_from_corner_points(P_seen).T_points_from_r2[:3, 0]
        except (DegenerateGeometryError, np.linalg.LinAlgError):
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
        self, images: tuple[np.ndarray, np.ndarray], timer: Timer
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
            if not in_image(corners, ctx.width_px, ctx.height_px):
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
        timer: Timer,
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


def _plausible_pairs(
    ctx: VisionContext, left: list[_LineTracks], right: list[_LineTracks]
) -> list[tuple[_LineTracks, _LineTracks]]:
    """The left × right hypotheses whose inner triangle, triangulated, has the model's
    side lengths within 25 % (all pairs at once): the full checks run on these only."""
    M = ctx.corners_r2_xyz[1::2]
    pairs = [(a, b) for a in left for b in right]
    if not pairs or not np.isfinite(M).all():
        return pairs
    cal = ctx.calibration
    uv_l = np.concatenate([a.corners[0, 1::2] for a, _ in pairs])
    uv_r = np.concatenate([b.corners[0, 1::2] for _, b in pairs])
    try:
        P = triangulate(cal.C_left, cal.C_right, uv_l, uv_r).reshape(len(pairs), 3, 3)
    except np.linalg.LinAlgError:
        return pairs
    sides = np.linalg.norm(P - P[:, NEXT_VERTEX], axis=2)
    model = np.linalg.norm(M - M[NEXT_VERTEX], axis=1)
    keep = np.all(np.abs(sides / model - 1.0) < 0.25, axis=1)
    return [p for p, k in zip(pairs, keep, strict=True) if k]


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
