"""Pose-extraction algorithms behind one interface, and their registry.

An algorithm turns a stereo pair into a ``SupportMeasurement``. It is created once per
image sequence (``make(context)``) and may keep state from frame to frame (tracking). The
registry holds the built-in ones; users add theirs with ``register`` in their own code, or
name a class as ``--algorithm package.module:ClassName`` without editing capturekit.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

import numpy as np

from capturekit.core.camera.measurement import MeasurementStatus, PoseNoise, SupportMeasurement
from capturekit.errors import CaptureKitError, ScenarioError
from capturekit.vision import acquire, steps
from capturekit.vision.interface import Algorithm, FrameInfo, VisionContext
from capturekit.vision.pose import Timer, in_image, pose_from_corners, recognised
from capturekit.vision.steps import Line, NotRecognisedError
from capturekit.vision.subpixel import SubpixelAlgorithm
from capturekit.vision.tracked import SIDES, Tracked, best_result, reference_points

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


@register("paper")
class PaperAlgorithm(Tracked):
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
        houghs = {side: self.hough(images[side], timer, *self.HOUGH) for side in SIDES}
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
        for side in SIDES:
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
        k = best_result(results)
        if k is None:
            return SupportMeasurement(
                MeasurementStatus.DEGENERATE,
                timings_ms=timer.ms,
                detail=f"none of {len(pairs)} hypotheses passed the model checks",
            )
        for side, (found, corners) in zip(SIDES, pairs[k], strict=True):
            self.refs[side] = reference_points(found["right_outer"], found["right_inner"], corners)
        return results[k]

    def _from_refs(
        self, houghs: dict[str, tuple[list[Line], np.ndarray]], timer: Timer
    ) -> SupportMeasurement:
        """The paper's recognition from the reference points (the operator's, or tracked)."""
        ctx = self.ctx
        found: dict[str, tuple[dict[str, Line], np.ndarray]] = {}
        for side in SIDES:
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
        if recognised(result):  # tracked on, even where too uncertain to be a pose
            for side in SIDES:
                lines, corners = found[side]
                self.refs[side] = reference_points(
                    lines["right_outer"], lines["right_inner"], corners
                )
        return result


register("subpixel")(SubpixelAlgorithm)


def available() -> list[str]:
    return sorted(REGISTRY)


__all__ = [
    "REGISTRY",
    "Algorithm",
    "CaptureKitError",
    "PaperAlgorithm",
    "SubpixelAlgorithm",
    "VisionContext",
    "available",
    "get_algorithm",
    "register",
]
