"""``subpixel``: the support's model fitted to sub-pixel edges of both images, verified on
every frame, and tracked from frame to frame (docs/vision.md).

Each frame, the model's twelve lines at the last verified pose (six per image, the side
walls in them: ``model_fit.model_lines``) say where to look: each line is re-measured from
gradient peaks across it (``refine.sample_lines``), and the pose is fitted to all the edge
points of both images at once (``model_fit.fit_pose``) and verified (``verify``). No Hough
transform, no triangulation of corners: the rigid model ties the lines of both images
together. A frame whose verification fails is not ``ok``, and the support is looked for
again in the same frame.

Looking for it (``vision.acquisition``): ``"auto"`` takes every opening of the bright
regions in either image (``acquire``), each of its three labellings, and the planar pose of
the labelling's six corners in that image alone (``cv2.solvePnPGeneric``, IPPE: both
solutions of a plane's pose); ``"operator"`` takes the paper's recognition from Pr1/Pr2 in
each image. From each such start the model is fitted to both images three times over, and
the verified fits are compared: one pose (or several that agree) is the measurement; two
that disagree are no measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import cv2
import numpy as np

from capturekit.core.camera.measurement import MeasurementStatus, SupportMeasurement
from capturekit.core.camera.pixel_box import PixelBox
from capturekit.core.config.sensing import Acquisition
from capturekit.core.spatial.frames import FloatArray, invert_transform
from capturekit.core.target.support import frames_from_corner_points
from capturekit.vision import acquire, steps
from capturekit.vision.arm_mask import motion_bound_rad
from capturekit.vision.bus_fusion import BusFusion
from capturekit.vision.interface import FrameInfo, VisionContext
from capturekit.vision.model_fit import (
    ModelLines,
    PoseFit,
    SupportModel,
    fit_pose,
    line_errors,
    model_lines,
    reprojected,
)
from capturekit.vision.occlusion import clear_stations
from capturekit.vision.pose import TOO_UNCERTAIN, Timer, beyond_precision
from capturekit.vision.refine import READ_MARGIN_PX, LineSamples, sample_lines
from capturekit.vision.steps import Line, NotRecognisedError
from capturekit.vision.tracked import SIDES, Tracked, reference_points
from capturekit.vision.verify import Verdict, verify
from capturekit.vision.walls import Illumination

STATIONS = 64  # per line, between its corners (the ends trimmed)
GROUP = 4  # neighbouring stations' profiles averaged: 16 edge points per line
TRIM = 0.06  # of each line at either end, where the bars meet
ROUNDS = 3  # model fits from a start found in the images
# The side walls and the bus's shadow are worked out again once the view has changed by
# this much (``SubpixelAlgorithm._view``).
VIEW_TURN_DEG, VIEW_RANGE = 1.0, 0.03
# Where the stations, and the groups of them, lie along each line, as fractions of it.
_STATIONS = np.linspace(TRIM, 1.0 - TRIM, STATIONS)
_FRACTIONS = _STATIONS.reshape(-1, GROUP).mean(axis=1)
# Verified fits from different starts that differ by more than this are different poses.
SAME_POSE_M, SAME_POSE_DEG = 0.02, 2.0
# A start whose corners lie farther than this from its own planar pose (in the image it was
# found in: 2 px and this many bar widths, for the side walls the corners hold) is no start;
# a wrong labelling's corners miss by about five bar widths.
MAX_START_PX, MAX_START_BARS = 2.0, 2.0
MAX_STARTS = 16  # tried per frame, the nearest to their own planar pose first
# A fit whose median line lies farther than this from the model's (px) is not refined on:
# from a start near the pose the lines converge to tenths of a pixel.
HOPELESS_PX = 1.0
MIN_START_POINTS = 6  # edge points of each line re-fitted in the image an opening is in


class _WholeImagesNeededError(Exception):
    """Raised in ``track`` where the frame needs pixels outside the tracking region."""


@dataclass(frozen=True)
class _Fitted:
    fit: PoseFit
    samples: LineSamples
    verdict: Verdict


class SubpixelAlgorithm(Tracked):
    """The support's model fitted to the sub-pixel edges of both images and verified on
    every frame, tracked from the last verified pose (the module doc)."""

    HOUGH = (0.5, 0.25)  # ρ bin (px), θ bin (°): the operator's first detection only

    def __init__(self, ctx: VisionContext):
        super().__init__(ctx)
        self.model = SupportModel.of(
            ctx.corners_r2_xyz,
            ctx.bar_thickness_m,
            ctx.calibration,
            ctx.panel_gap_m,
            (ctx.bus_size_m, ctx.T_bus_from_r2),
        )
        M = np.asarray(ctx.corners_r2_xyz, float)
        self.T_r2_from_cap = frames_from_corner_points(M).T_points_from_cap
        self.T: FloatArray | None = None  # the last verified pose of Σ_R2 in Σ_R1
        self.lines: ModelLines | None = None  # the model's lines there: where to look next
        # The pose the side walls and the bus's shadow were last worked out at (``_view``).
        self._view_at: FloatArray | None = None
        self._view_lines: ModelLines | None = None
        self._hidden: FloatArray | None = None
        self._refs_from: ModelLines | None = None  # the lines Pr1/Pr2 are to be taken from
        self._light_now: Illumination | None = ctx.illumination  # this frame's lighting
        self._arm_now: FloatArray | None = None  # this frame's arm capsules in Σ_R1
        self._arm_key: bytes | None = None  # the encoder angles they were placed at
        self._arm_capsules: FloatArray | None = None
        # The angles, the pose and the angle by which the arm missed the support there.
        self._arm_clear: tuple[bytes | None, FloatArray, float] | None = None
        self._focal_px = float(ctx.calibration.K_left[0, 0])
        # How far the model's lines (their side walls included) reach from Σ_R2's origin.
        reach = np.linalg.norm(self.model.ends_r2, axis=-1).max() + 2.0 * self.model.thickness_m
        self._reach_m = float(reach)
        self._rig = self.model.centres_r1.mean(axis=0)  # the stereo pair's midpoint, Σ_R1
        self._region_only = False  # in ``track``: the images may hold the region alone

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> SupportMeasurement:
        timer = Timer()
        images = (left, right)
        tracked = self._tracked(images, info, timer)
        if tracked is not None:
            return tracked
        light = self._light_now
        if self.ctx.acquisition is Acquisition.AUTO:
            starts = self._auto_starts(images, timer)
        else:
            starts = self._operator_starts(images, timer)
        if isinstance(starts, SupportMeasurement):
            return starts
        return self._from_starts(images, starts, light, timer)

    def tracking_region(self) -> tuple[PixelBox, PixelBox] | None:
        """The pixels of the left and right image that ``track`` reads (None: no support
        tracked, or its lines are no lines: ``measure`` needs the whole images). Tracking
        samples about the last verified pose's lines only (``_fit_round``): within
        ``refine.READ_MARGIN_PX`` of their corners' bounding box."""
        lines = self.lines
        if self.T is None or lines is None or not np.isfinite(lines.corners_uv).all():
            return None
        w, h = self.ctx.width_px, self.ctx.height_px
        left, right = (PixelBox.around(lines.corners_uv[k], READ_MARGIN_PX, w, h) for k in range(2))
        return left, right

    def track(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> SupportMeasurement | None:
        """The frame's measurement where the tracked support's fit verifies; else None:
        the support lost (``measure`` looks for it again, in the whole images), or a fit
        that needs the bus's contour (``_with_bus``: outside the region; tracking is kept,
        and ``measure`` fits the frame again on the whole images). Reads only
        ``tracking_region``'s pixels; ``track`` then ``measure`` on such a frame is
        ``measure`` on it, bit for bit."""
        self._region_only = True
        try:
            return self._tracked((left, right), info, Timer())
        except _WholeImagesNeededError:
            return None  # tracked, but the frame is to be measured whole: as it stands
        finally:
            self._region_only = False

    def _tracked(
        self, images: tuple[np.ndarray, np.ndarray], info: FrameInfo | None, timer: Timer
    ) -> SupportMeasurement | None:
        light = self._light_now = self._light(info)
        self._arm_now = self._arm(info)
        if self.T is None or self.lines is None:
            return None
        tracked = self._track(images, self.T, self.lines, light, timer)
        if tracked.ok:
            return tracked
        self.T = self.lines = self._view_at = self._view_lines = None  # lost: look again
        return None

    def _light(self, info: FrameInfo | None) -> Illumination | None:
        light = self.ctx.illumination
        if light is not None and info is not None and info.sun_direction_r1 is not None:
            light = replace(light, sun_direction_r1=np.asarray(info.sun_direction_r1, float))
        return light

    def _arm(self, info: FrameInfo | None) -> FloatArray | None:
        """The arm's capsules in Σ_R1 at this frame's encoder angles (None: not masked);
        the last frame's while the angles are the same (the arm held)."""
        arm = self.ctx.arm
        if arm is None or info is None or info.arm_joint_angles_rad is None:
            return None
        key = np.asarray(info.arm_joint_angles_rad, float).tobytes()
        if self._arm_key != key:
            self._arm_key, self._arm_capsules = key, arm.capsules_r1(info.arm_joint_angles_rad)
        return self._arm_capsules

    def _hidden_stations(
        self, T: FloatArray, lines: ModelLines, bus: np.ndarray | None
    ) -> np.ndarray | None:
        """The stations no edge is measured at: those the bus spoils (``bus``, worked out
        for the view) and those the arm spoils in this frame (``arm_mask``)."""
        if self._arm_now is None or self.ctx.arm is None:
            return bus
        clear = self._arm_clear  # the arm held, and far from the support at the last look
        if (
            clear is not None
            and clear[0] == self._arm_key
            and motion_bound_rad(clear[1], T, self._reach_m) < 0.5 * clear[2]
        ):
            return bus
        arm, gap = self.ctx.arm.hidden_stations(
            self._arm_now, self.model.centres_r1, self._focal_px, T, lines, _STATIONS, GROUP
        )
        self._arm_clear = (self._arm_key, T, gap) if gap > 0.0 else None
        if arm is None or bus is None:
            return arm if bus is None else bus
        return bus | arm

    def _track(
        self,
        images: tuple[np.ndarray, np.ndarray],
        T: FloatArray,
        lines: ModelLines,
        light: Illumination | None,
        timer: Timer,
    ) -> SupportMeasurement:
        """One model fit about the last pose's lines."""
        fitted = self._fit_round(images, T, lines, timer)
        if fitted is None:
            return self._failed(MeasurementStatus.DEGENERATE, "no pose from the lines", timer)
        return self._result(self._with_bus(fitted, images, light), light, timer)

    def _fit_round(
        self,
        images: tuple[np.ndarray, np.ndarray],
        T: FloatArray,
        lines: ModelLines,
        timer: Timer,
        windows: bool = True,
        iterations: int = 1,
    ) -> _Fitted | None:
        """Sample both images about the model's lines at T, fit (``iterations`` steps),
        verify; None where the model's lines are no lines there (a start far off)."""
        if not (np.isfinite(lines.offsets).all() and np.isfinite(lines.corners_uv).all()):
            return None
        if lines is self.lines and self._view_lines is not None:
            hidden = self._hidden  # tracking: what the bus hid at the last view
        else:
            hidden = clear_stations(self.model, T, lines, _FRACTIONS, self._light_now)
        hidden = self._hidden_stations(T, lines, hidden)
        samples = sample_lines(
            images,
            lines.normals,
            lines.offsets,
            lines.corners_uv,
            STATIONS,
            TRIM,
            GROUP,
            lines.window if windows else None,
            smooth=True,
            hidden=hidden,
            grey_levels=True,
            centroid=True,
        )
        timer.lap("refine")
        cfg = self.ctx.verify
        errors = line_errors(lines, cfg.model_error_px, cfg.locked_error_px)
        fit = fit_pose(self.model, lines, samples, T, iterations, errors)
        timer.lap("triangulate")  # the 3-D step: the model's pose
        if fit is None:
            return None
        verdict = verify(fit, samples, STATIONS // GROUP, self.ctx.verify)
        timer.lap("frames")
        return _Fitted(fit, samples, verdict)

    @cached_property
    def _bus(self) -> BusFusion | None:
        """The bus's contour, for far poses the support's edges alone leave imprecise
        (None: the bus is not known); made when first needed."""
        return BusFusion.of(self.ctx)

    def _with_bus(
        self, fitted: _Fitted, images: tuple[np.ndarray, np.ndarray], light: Illumination | None
    ) -> _Fitted:
        """A fit refused by the precision test alone, made precise by the bus's contour where
        it can be (``vision.bus_fusion``); any other fit as it is."""
        verdict = fitted.verdict
        if verdict.ok or not verdict.detail.startswith(TOO_UNCERTAIN) or self._bus is None:
            return fitted
        if self._region_only:
            raise _WholeImagesNeededError  # the bus lies outside the tracked region (``track``)
        sun = None if light is None else light.sun_direction_r1
        fused = self._bus.fuse(*images, fitted.fit.T_r1_from_r2, verdict.covariance, sun)
        if fused is None:
            return fitted
        excess = beyond_precision(fused.covariance, self.ctx.verify)
        if excess is not None:
            detail = f"{TOO_UNCERTAIN} with the bus: {excess}"
            return replace(fitted, verdict=replace(verdict, detail=detail))
        fit = replace(fitted.fit, T_r1_from_r2=fused.T_r1_from_r2)
        return _Fitted(
            fit,
            fitted.samples,
            replace(verdict, ok=True, detail="with the bus", covariance=fused.covariance),
        )

    def _result(
        self, fitted: _Fitted, light: Illumination | None, timer: Timer
    ) -> SupportMeasurement:
        """The measurement of a fit: ok (and tracked from) only if verified."""
        fit, verdict = fitted.fit, fitted.verdict
        if not verdict.ok:
            status = (
                MeasurementStatus.OUT_OF_VIEW
                if verdict.detail.endswith("lines in view")
                else MeasurementStatus.NOT_RECOGNISED
                if verdict.detail.endswith("no edge")
                else MeasurementStatus.DEGENERATE
            )
            return self._failed(status, verdict.detail, timer, fit)
        T = fit.T_r1_from_r2
        lines = self._view(T, light)
        self.T, self.lines = T, lines
        self._refs_from = lines  # the reference points follow, when they are needed
        M = self.model.corners_r2
        corners_uv = lines.face_uv  # P1–P6 of the face the cameras see
        timer.lap("frames")
        return SupportMeasurement(
            MeasurementStatus.OK,
            T,
            T @ self.T_r2_from_cap,
            corners_uv[0],
            corners_uv[1],
            M @ T[:3, :3].T + T[:3, 3],
            timer.ms,
            residual_px=float(np.nanmax(fit.residual_px)),
            covariance=verdict.covariance,
            detail=verdict.detail,  # "" or how it was made precise ("with the bus")
        )

    def _view(self, T: FloatArray, light: Illumination | None) -> ModelLines:
        """The model's lines at a verified pose, for the next frame: its side walls and
        what the bus hides worked out again only when the view has changed, since they
        were, by more than ``VIEW_TURN_DEG`` (the support's attitude, or the direction it is
        seen from) or ``VIEW_RANGE`` of the range (they change slowly with the view), else
        the same edges projected from the new pose."""
        known = self._view_at is not None and self._view_lines is not None
        if known and _same_view(self._view_at, T, self._rig):  # type: ignore[arg-type]
            return reprojected(self.model, self._view_lines, T)  # type: ignore[arg-type]
        lines = model_lines(self.model, T, light)
        self._view_at, self._view_lines = T, lines
        self._hidden = clear_stations(self.model, T, lines, _FRACTIONS, light)
        return lines

    @staticmethod
    def _failed(
        status: MeasurementStatus, detail: str, timer: Timer, fit: PoseFit | None = None
    ) -> SupportMeasurement:
        residual = float(np.nanmax(fit.residual_px)) if fit is not None else float("nan")
        return SupportMeasurement(status, timings_ms=timer.ms, detail=detail, residual_px=residual)

    def _from_starts(
        self,
        images: tuple[np.ndarray, np.ndarray],
        starts: list[FloatArray],
        light: Illumination | None,
        timer: Timer,
    ) -> SupportMeasurement:
        """The model fitted from each start; the verified pose, if no other pose that the
        lines fit as well (verified, or consistent but imprecise) differs from it."""
        consistent: list[_Fitted] = []
        last: _Fitted | None = None
        for T0 in starts[:MAX_STARTS]:
            if any(_near_start(T0, v.fit.T_r1_from_r2) for v in consistent if v.verdict.ok):
                continue  # a start of a pose already verified
            fitted = self._rounds(images, T0, light, timer)
            if fitted is None:
                continue
            if fitted.verdict.consistent:
                consistent.append(fitted)
            if not fitted.verdict.ok and (last is None or _closeness(fitted) < _closeness(last)):
                last = fitted  # the failure to report: the fit nearest the model
        verified = [v for v in consistent if v.verdict.ok]
        if not verified:
            if last is None:
                return self._failed(
                    MeasurementStatus.NOT_RECOGNISED, f"none of {len(starts)} starts fitted", timer
                )
            if any(not _same_pose(last.fit.T_r1_from_r2, v.fit.T_r1_from_r2) for v in consistent):
                return self._result(last, light, timer)  # not made precise: another pose fits
            return self._result(self._with_bus(last, images, light), light, timer)
        best = min(verified, key=lambda v: v.verdict.chi2_dof)
        others = [
            v for v in consistent if not _same_pose(best.fit.T_r1_from_r2, v.fit.T_r1_from_r2)
        ]
        if others:
            return self._failed(
                MeasurementStatus.DEGENERATE,
                f"ambiguous: {len(others) + 1} different poses fit the lines",
                timer,
            )
        return self._result(best, light, timer)

    def _rounds(
        self,
        images: tuple[np.ndarray, np.ndarray],
        T0: FloatArray,
        light: Illumination | None,
        timer: Timer,
    ) -> _Fitted | None:
        """``ROUNDS`` fits, each about the model's lines at the last one's pose (the first
        without the side walls' search windows: its start may be off by more)."""
        T, fitted = T0, None
        for k in range(ROUNDS):
            lines = model_lines(self.model, T, light)
            fitted = self._fit_round(images, T, lines, timer, windows=k > 0, iterations=2)
            if fitted is None:
                return None
            if float(np.nanmedian(fitted.fit.residual_px)) > HOPELESS_PX:
                return fitted  # the lines are not the model's: no more rounds
            T = fitted.fit.T_r1_from_r2
        return fitted

    def _auto_starts(
        self, images: tuple[np.ndarray, np.ndarray], timer: Timer
    ) -> list[FloatArray] | SupportMeasurement:
        """The planar poses of every labelling of every opening in either image, nearest
        to its own corners first."""
        starts: list[tuple[float, FloatArray]] = []
        for k, image in enumerate(images):
            for opening in acquire.find_openings(image):
                refined = self._refined_opening(image, opening)
                best = refined or opening
                limit = MAX_START_PX + MAX_START_BARS * float(np.median(best.widths_px))
                for lines in acquire.hypotheses(best):
                    starts += self._planar_poses(k, lines, limit)
        timer.lap("acquire")
        if not starts:
            return self._failed(MeasurementStatus.NOT_RECOGNISED, "no support hypothesis", timer)
        return [T for _, T in sorted(starts, key=lambda s: s[0])]

    @staticmethod
    def _refined_opening(image: np.ndarray, opening: acquire.Opening) -> acquire.Opening | None:
        """The opening's six lines re-fitted to the image's edges twice (its first
        labelling's: the lines do not depend on which side is called what), as an opening
        again; None where the lines have too few edge points."""
        lines = acquire.hypotheses(opening)[0]
        n, c = steps.line_arrays(lines)
        n, c = n[None], c[None]
        for _ in range(2):
            corners, parallel = steps.intersect_arrays(n, c)
            if parallel.any():
                return None
            fit = sample_lines(
                (image,),
                n,
                c,
                corners,
                STATIONS,
                TRIM,
                GROUP,
                smooth=True,
                grey_levels=True,
                centroid=True,
            )
            if (fit.used < MIN_START_POINTS).any():
                return None
            n, c = fit.normals, fit.offsets
        return acquire.refit(opening, lines, steps.lines_from_arrays(n[0], c[0]))

    def _operator_starts(
        self, images: tuple[np.ndarray, np.ndarray], timer: Timer
    ) -> list[FloatArray] | SupportMeasurement:
        """The paper's recognition from Pr1/Pr2 in each image (``Tracked.detect``), tracked
        from the last verified lines."""
        lines_then = self._refs_from
        if lines_then is not None:
            for k, side in enumerate(SIDES):
                n, c = lines_then.normals[k], lines_then.offsets[k]
                # LINE_NAMES[0] and [1]: the right edge's outer and inner lines.
                self.refs[side] = reference_points(
                    Line(n[0], float(c[0])), Line(n[1], float(c[1])), lines_then.corners_uv[k]
                )
        starts: list[tuple[float, FloatArray]] = []
        failure = ""
        for k, (side, image) in enumerate(zip(SIDES, images, strict=True)):
            try:
                lines, _ = self.detect(image, side, timer, *self.HOUGH)
            except NotRecognisedError as exc:
                failure = f"{side}: {exc}"
                continue
            widths = [abs(lines[f"{e}_outer"].c - lines[f"{e}_inner"].c) for e in ("right",)]
            starts += self._planar_poses(k, lines, MAX_START_PX + MAX_START_BARS * widths[0])
        if not starts:
            return self._failed(
                MeasurementStatus.NOT_RECOGNISED, failure or "no support hypothesis", timer
            )
        return [T for _, T in sorted(starts, key=lambda s: s[0])]

    def _planar_poses(
        self, camera: int, lines: dict[str, Line], max_miss_px: float
    ) -> list[tuple[float, FloatArray]]:
        """The poses of Σ_R2 in Σ_R1 whose model corners project onto the six lines'
        corners in one image within ``max_miss_px``, with the largest distance of each."""
        try:
            corners = steps.corner_points(lines)
        except NotRecognisedError:
            return []
        cal = self.ctx.calibration
        K = (cal.K_left, cal.K_right)[camera]
        T_r1_from_cam = (cal.T_r1_from_left, cal.T_r1_from_right)[camera]
        obj = np.ascontiguousarray(self.model.corners_r2, dtype=np.float64)
        img = np.ascontiguousarray(corners, dtype=np.float64)
        if not np.all(np.isfinite(img)):
            return []
        try:
            n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, None, flags=cv2.SOLVEPNP_IPPE)
        except cv2.error:
            return []
        out = []
        for rvec, tvec in zip(rvecs[:n], tvecs[:n], strict=True):
            T_cam_from_r2 = np.eye(4)
            T_cam_from_r2[:3, :3] = cv2.Rodrigues(rvec)[0]
            T_cam_from_r2[:3, 3] = np.asarray(tvec, float).ravel()
            if T_cam_from_r2[2, 3] <= 0:
                continue
            proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
            miss = float(np.linalg.norm(proj.reshape(-1, 2) - img, axis=1).max())
            if miss <= max_miss_px:
                out.append((miss, T_r1_from_cam @ T_cam_from_r2))
        return out


def _same_view(T0: FloatArray, T: FloatArray, rig: FloatArray) -> bool:
    """Whether the support at T is seen as at T0 (``SubpixelAlgorithm._view``): turned by
    less than ``VIEW_TURN_DEG``, the cameras seen from it within ``VIEW_TURN_DEG`` of the
    direction and ``VIEW_RANGE`` of the distance they were. Plain floats: ~10 µs."""
    R0, R = T0[:3, :3].tolist(), T[:3, :3].tolist()
    trace = sum(R0[i][j] * R[i][j] for i in range(3) for j in range(3))
    cos_limit = math.cos(math.radians(VIEW_TURN_DEG))
    if 0.5 * (trace - 1.0) < cos_limit:
        return False
    # Where the cameras are, seen from the support (in Σ_R2), then and now.
    d0 = (rig - T0[:3, 3]).tolist()
    d1 = (rig - T[:3, 3]).tolist()
    v0 = [sum(R0[i][j] * d0[i] for i in range(3)) for j in range(3)]
    v1 = [sum(R[i][j] * d1[i] for i in range(3)) for j in range(3)]
    n0, n1 = math.sqrt(sum(x * x for x in v0)), math.sqrt(sum(x * x for x in v1))
    cos_seen = sum(a * b for a, b in zip(v0, v1, strict=True)) / (n0 * n1)
    return cos_seen >= cos_limit and abs(n1 / n0 - 1.0) < VIEW_RANGE


def _closeness(fitted: _Fitted) -> float:
    """How far a failed fit is from passing: its largest line residual (px)."""
    r = fitted.fit.residual_px
    return float(np.nanmax(r)) if np.isfinite(r).any() else float("inf")


def _near_start(start: FloatArray, pose: FloatArray) -> bool:
    """Whether a planar start is one of a pose found: within 5 % of the range (the depth of
    a planar pose from one image) and 5°."""
    d = invert_transform(start) @ pose
    angle = np.degrees(np.arccos(np.clip(0.5 * (np.trace(d[:3, :3]) - 1.0), -1.0, 1.0)))
    reach = 0.05 * float(np.linalg.norm(pose[:3, 3])) + SAME_POSE_M
    return bool(np.linalg.norm(start[:3, 3] - pose[:3, 3]) < reach and angle < 5.0)


def _same_pose(a: FloatArray, b: FloatArray) -> bool:
    d = invert_transform(a) @ b
    angle = np.degrees(np.arccos(np.clip(0.5 * (np.trace(d[:3, :3]) - 1.0), -1.0, 1.0)))
    return bool(np.linalg.norm(a[:3, 3] - b[:3, 3]) < SAME_POSE_M and angle < SAME_POSE_DEG)
