"""``body_contour``: the pose of the target's bus box (Σ_B, the body frame: the paper's Σ_R of
Section 4.2, built on the main body's vertices) from the base stereo pair, the far-range
backup of the support's measurement.

1. **Detection** (the first frame, and after a loss; ``vision.features.contour_detect``): the
   thick bright regions of each image (the bus's lit faces; the support's bars, the panel's
   grid and the stars opened away), paired left to right by rows, size and the disparity
   of their column profiles; for each pair, an attitude grid about the one the mission
   expects (``FeatureContext.R_r1_from_body_prior``: the approach's desired relative
   attitude), each drawn as the box's lit faces sized and centred on the region and scored
   by its correlation with the image, coarse to fine; the best three are the fit's starts.
   The pairs are tried in turn until one gives a verified fit.
2. **Model fit** (``vision.features.contour_model``): from each start, four rounds of
   sampling the used edges' sub-pixel points (windows 12, 6, 3, 2 px) and fitting the six
   degrees of freedom to both images at once. A fit is **verified** when its RMS distance is
   under ``MAX_RMS_PX``, at least ``MIN_INLIER_FRACTION`` of the stations inlie in each
   image, in each image at least three edges in two directions are confirmed (half their
   stations inlying), and the drawn lit faces correlate with the image round them
   (``contour_detect.photometric_score`` ≥ ``MIN_PHOTOMETRIC``: a lit panel of the bus's
   height is not the bus): the box's dimensions, the stereo disparity, both images'
   outlines and the shading agree. Of the verified fits the one with the smallest RMS over
   its inlying share of stations (``_badness``) is kept.
3. **The mirror check**: a face seen obliquely images almost as its mirror about the line of
   sight does (the planar pose ambiguity; at 12 m the stereo baseline barely tells them
   apart). The kept fit's mirror pose is fitted too; the one better by 15 % is the
   measurement, and where neither is, none (``degenerate``). The box's symmetries (24
   rotations for a cube) are resolved by the expected attitude: the reported Σ_B is the
   one closest to it, correct while the true relative attitude is within 45° of it.
4. **Tracking**: the next frame starts from the last pose extrapolated at constant velocity
   (two rounds: 4 and 2 px, the same verification, the mirror check every
   ``MIRROR_EVERY`` frames); a detection where that fails.

The bus must be wholly in both images: where a seen vertex falls outside either, the status
is ``out_of_view`` (no pose). Close in, the bus fills more than the image (the paper's 1 m
bus at about 2.5 m, less where the target is turned or off-centre).
"""

from __future__ import annotations

from dataclasses import replace
from typing import ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.camera.feature_measurement import FeatureMeasurement
from capturekit.core.camera.measurement import MeasurementStatus
from capturekit.core.spatial.frames import FloatArray, transform
from capturekit.vision.features.contour_detect import (
    StartFinder,
    bus_regions,
    photometric_score,
    region_pairs,
)
from capturekit.vision.features.contour_model import (
    BoxFit,
    BoxModel,
    BoxPose,
    edge_points,
    fit_box,
    front_faces,
    project,
    smoothed,
    stations,
    summarise,
)
from capturekit.vision.features.interface import FeatureContext, register_feature_algorithm
from capturekit.vision.features.ring_fit import Camera
from capturekit.vision.interface import FrameInfo
from capturekit.vision.pose import Timer

DETECT_ROUNDS = ((12.0, 3), (6.0, 3), (3.0, 3), (2.0, 2))  # (window px, Gauss–Newton steps)
TRACK_ROUNDS = ((4.0, 2), (2.0, 2))
REFINE_ROUNDS = ((6.0, 3), (3.0, 2), (2.0, 2))  # from a known pose (refine_from)
MAX_PAIRS = 3  # left/right region pairs tried
MIRROR_ROUNDS = ((6.0, 3), (3.0, 3), (2.0, 3), (2.0, 3))
MIRROR_EVERY = 8  # tracked frames between mirror checks
MIRROR_RATIO = 1.15  # the better of a pose and its mirror by this much (_badness), else ambiguous
MAX_RMS_PX = 0.4
MIN_PHOTOMETRIC = 0.8  # the drawn lit faces' correlation with the image round them
MIN_INLIER_FRACTION = 0.75  # of the strong edges' stations, each image (0.4 without the Sun)
MIN_INLIERS = 16
MIN_EDGES = 3
COVARIANCE_INFLATION = 4.0  # the edge points' errors are correlated along an edge
BIAS_FLOOR = (0.003, 0.0005, 0.4)  # depth, across (of the range), attitude (deg): _floor
RANGE_M = (0.5, 80.0)


def _rotation(axis: FloatArray, angle: float) -> FloatArray:
    a = np.asarray(axis, float)
    return np.asarray(Rotation.from_rotvec(angle * a / np.linalg.norm(a)).as_matrix())


def _badness(fit: BoxFit) -> float:
    """RMS over the smaller inlying share of the stations: a pose whose predicted edges are
    partly not in the images (a mirror pose's other faces) is worse than its RMS says."""
    share = min(fit.inliers[k] / max(fit.stations[k], 1) for k in (0, 1))
    return fit.rms_px / max(share, 1e-3)


def _angle_deg(A: FloatArray, B: FloatArray) -> float:
    c = (np.trace(A.T @ B) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


@register_feature_algorithm("body_contour")
class BodyContourAlgorithm:
    """The bus box's pose from its visible edges in both images (see the module doc)."""

    KINDS: ClassVar[tuple[str, ...]] = ("body_contour",)

    def __init__(self, ctx: FeatureContext):
        self.ctx = ctx
        self.model = BoxModel.of_size(ctx.body_size_xyz)
        cal = ctx.calibration
        self.cams = (Camera.from_projection(cal.C_left), Camera.from_projection(cal.C_right))
        prior = ctx.R_r1_from_body_prior
        self.R_prior = np.eye(3) if prior is None else np.asarray(prior, float)
        self.symmetries = self.model.symmetries()
        self.finder = StartFinder(self.model, self.cams, self.R_prior)
        self.track: BoxPose | None = None
        self.previous: BoxPose | None = None
        self.tracked = 0  # frames tracked since the last detection

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> FeatureMeasurement:
        timer = Timer()
        sun = None if info is None else info.sun_direction_r1
        images = (smoothed(left), smoothed(right))
        timer.lap("smooth")
        fit = None
        if self.track is not None:
            self.tracked += 1  # the mirror check now and then: a wrong track is dropped
            check = self.tracked % MIRROR_EVERY == 0
            fit = self._refine(images, [self._predicted()], sun, TRACK_ROUNDS, mirror=check)
            timer.lap("track")
        if fit is None:
            self.track = self.previous = None
            self.tracked = 0
            regions = [bus_regions(img) for img in (left, right)]
            w, h = self.ctx.width_px, self.ctx.height_px
            cut = any(r.touches_border(w, h) for rs in regions for r in rs)
            if not regions[0] or not regions[1]:
                side = "left" if not regions[0] else "right"
                status = MeasurementStatus.OUT_OF_VIEW if cut else MeasurementStatus.NOT_RECOGNISED
                return self._fail(status, timer, f"{side}: no bus")
            pairs = region_pairs(*regions)
            # A region cut by an image's border is no bus wholly in view: not fitted.
            whole = [p for p in pairs if not any(r.touches_border(w, h) for r in p[:2])]
            if not whole:
                status = (
                    MeasurementStatus.OUT_OF_VIEW
                    if pairs and cut
                    else MeasurementStatus.NOT_RECOGNISED
                )
                detail = (
                    "the bus cut by an image's border"
                    if pairs and cut
                    else "left/right regions disagree"
                )
                return self._fail(status, timer, detail)
            pairs = whole[:MAX_PAIRS]
            tried = 0
            for pair in pairs:  # the most alike first; the first verified fit is kept
                starts = [p for _, p in self.finder.starts(images[0], pair, sun)]
                mirrored = self._mirror(starts[0]) if starts else None
                starts += [mirrored] if mirrored is not None else []  # the ambiguity's other
                tried += len(starts)
                fit = self._refine(images, starts, sun, DETECT_ROUNDS)
                if fit is not None:
                    break
            timer.lap("detect")
            if fit is None:
                status = MeasurementStatus.DEGENERATE
                return self._fail(status, timer, f"none of {tried} starts verified")
        if not self._in_view(fit.pose):
            self.track = self.previous = None
            return self._fail(MeasurementStatus.OUT_OF_VIEW, timer, "a vertex outside an image")
        pose, S = self._nearest_symmetry(fit.pose)
        self.previous, self.track = self.track, pose
        return self._measurement(fit, pose, S, timer)

    def refine_from(
        self,
        left: np.ndarray,
        right: np.ndarray,
        T_r1_from_body: FloatArray,
        sun_direction_r1: FloatArray | None = None,
    ) -> FeatureMeasurement:
        """The bus's pose fitted from a pose known to be near (``vision.bus_fusion``: the
        support's, carried to the bus), verified as a tracked frame's but without a mirror
        check or a choice among the box's symmetries (the start decides both); not ok where
        it does not verify or a seen vertex leaves an image. Keeps no state."""
        timer = Timer()
        images = (smoothed(left), smoothed(right))
        T = np.asarray(T_r1_from_body, float)
        fit = self._checked(images, BoxPose(T[:3, :3], T[:3, 3]), sun_direction_r1, REFINE_ROUNDS)
        if fit is None:
            return self._fail(MeasurementStatus.DEGENERATE, timer, "the fit did not verify")
        if not self._in_view(fit.pose):
            return self._fail(MeasurementStatus.OUT_OF_VIEW, timer, "a vertex outside an image")
        return self._measurement(fit, fit.pose, np.eye(3), timer)

    # ---- the fit ---------------------------------------------------------------------

    def _predicted(self) -> BoxPose:
        last, prev = self.track, self.previous
        assert last is not None
        if prev is None:
            return last
        return BoxPose(last.R @ (prev.R.T @ last.R), 2.0 * last.t - prev.t)

    def _refine(
        self,
        images: tuple[np.ndarray, np.ndarray],
        starts: list[BoxPose],
        sun: FloatArray | None,
        rounds: tuple[tuple[float, int], ...],
        mirror: bool = True,
    ) -> BoxFit | None:
        """The verified fit with the smallest ``_badness``; with ``mirror``, None where the
        mirror pose of its nearest face fits about as well (see ``_mirror``)."""
        best: BoxFit | None = None
        for pose in starts:
            fit = self._checked(images, pose, sun, rounds)
            if fit is not None and (best is None or _badness(fit) < _badness(best)):
                best = fit
        if best is None or not mirror:
            return best
        other = self._mirror(best.pose)
        alt = None if other is None else self._checked(images, other, sun, MIRROR_ROUNDS)
        if alt is None or _angle_deg(alt.pose.R, best.pose.R) < 2.0:
            return best
        if _badness(alt) * MIRROR_RATIO < _badness(best):
            return alt
        if _badness(best) * MIRROR_RATIO < _badness(alt):
            return best
        return None  # two poses explain the images: not measured

    def _checked(
        self,
        images: tuple[np.ndarray, np.ndarray],
        pose: BoxPose,
        sun: FloatArray | None,
        rounds: tuple[tuple[float, int], ...],
    ) -> BoxFit | None:
        """The fit from ``pose``, if it is verified."""
        fit = self._fit_from(images, pose, sun, rounds)
        if fit is None:
            return None
        score = photometric_score(images[0], self.model, fit.pose, self.cams[0], sun)
        fit = replace(fit, photometric=score)
        return fit if self._verified(fit, sun is not None) else None

    def _mirror(self, pose: BoxPose) -> BoxPose | None:
        """The pose whose nearest face is the mirror image of this one's about the line of
        sight (the planar pose ambiguity: both faces project alike; only the other faces'
        edges, their shading and the stereo disparity across the face tell them apart),
        about that face's centre; None where the face is seen square on."""
        O = 0.5 * (self.cams[0].centre + self.cams[1].centre)
        best, k, s = -2.0, 0, 1.0
        for kk, ss in self.model.faces:
            c = pose.t + ss * self.model.half[kk] * pose.R[:, kk]
            v = (O - c) / np.linalg.norm(O - c)
            if float(ss * pose.R[:, kk] @ v) > best:
                best, k, s = float(ss * pose.R[:, kk] @ v), kk, ss
        c = pose.t + s * self.model.half[k] * pose.R[:, k]
        n, v = s * pose.R[:, k], (O - c) / np.linalg.norm(O - c)
        axis = np.cross(n, v)
        sin = float(np.linalg.norm(axis))
        if sin < np.sin(np.radians(1.0)):
            return None
        R = _rotation(axis, 2.0 * float(np.arctan2(sin, n @ v))) @ pose.R
        return BoxPose(R, c - s * self.model.half[k] * R[:, k])

    def _fit_from(
        self,
        images: tuple[np.ndarray, np.ndarray],
        pose: BoxPose,
        sun: FloatArray | None,
        rounds: tuple[tuple[float, int], ...],
    ) -> BoxFit | None:
        result = None
        for window, iterations in rounds:
            pts = [
                edge_points(images[k], stations(self.model, pose, cam, k, sun), window)
                for k, cam in enumerate(self.cams)
            ]
            result = fit_box(self.cams, pose, pts, iterations)
            if result is None:
                return None
            pose = result[0]
            if not RANGE_M[0] < float(np.linalg.norm(pose.t)) < RANGE_M[1]:
                return None
        assert result is not None
        pose, r, inl, JtJ = result
        return summarise(self.cams, pose, pts, r, inl, JtJ)

    def _verified(self, fit: BoxFit, sunlit: bool) -> bool:
        frac = MIN_INLIER_FRACTION if sunlit else 0.4
        return bool(
            fit.rms_px <= MAX_RMS_PX
            and fit.photometric >= MIN_PHOTOMETRIC
            and all(fit.inliers[k] >= max(MIN_INLIERS, frac * fit.stations[k]) for k in (0, 1))
            and all(fit.edges_found[k] >= MIN_EDGES and fit.directions[k] >= 2 for k in (0, 1))
        )

    def _in_view(self, pose: BoxPose) -> bool:
        w, h = self.ctx.width_px, self.ctx.height_px
        V = self.model.vertices @ pose.R.T + pose.t
        for cam in self.cams:
            front = front_faces(self.model, pose, cam)
            seen = np.zeros(8, bool)
            for j, (k, s) in enumerate(self.model.faces):
                if front[j]:
                    seen |= np.isclose(self.model.vertices[:, k], s * self.model.half[k])
            uv = project(cam.C, V[seen])
            if not np.all((uv >= 1.0) & (uv <= [w - 2.0, h - 2.0])):
                return False
        return True

    def _nearest_symmetry(self, pose: BoxPose) -> tuple[BoxPose, FloatArray]:
        """The box's pose among its symmetric ones closest to the expected attitude."""

        def angle(S: FloatArray) -> float:
            c = (np.trace(self.R_prior.T @ pose.R @ S) - 1.0) / 2.0
            return float(np.arccos(np.clip(c, -1.0, 1.0)))

        S = min(self.symmetries, key=angle)
        return BoxPose(pose.R @ S, pose.t), S

    def _floor(self, pose: BoxPose) -> FloatArray:
        """The covariance of the errors that do not average out from frame to frame (the
        edges' and the model's biases at a view): depth and across the line of sight in
        proportion to the range, attitude a constant (``BIAS_FLOOR``; the bench's RMS)."""
        O = 0.5 * (self.cams[0].centre + self.cams[1].centre)
        d = pose.t - O
        r = float(np.linalg.norm(d))
        u = d / r
        depth, lateral, attitude_deg = BIAS_FLOOR
        F = np.zeros((6, 6))
        F[:3, :3] = (depth * r) ** 2 * np.outer(u, u) + (lateral * r) ** 2 * (
            np.eye(3) - np.outer(u, u)
        )
        F[3:, 3:] = np.radians(attitude_deg) ** 2 * np.eye(3)
        return F

    def _measurement(
        self, fit: BoxFit, pose: BoxPose, S: FloatArray, timer: Timer
    ) -> FeatureMeasurement:
        G = np.eye(6)
        G[3:, 3:] = S.T  # the rotation error in the reported Σ_B
        cov = COVARIANCE_INFLATION * (G @ fit.covariance @ G.T) + self._floor(pose)
        timer.lap("pose")
        return FeatureMeasurement(
            MeasurementStatus.OK,
            self.ctx.feature.name,
            transform(pose.R, pose.t),
            np.full((4, 4), np.nan),
            cov,
            (False, False, False),
            fit.rms_px,
            timer.ms,
            f"{sum(fit.inliers)} edge points of {sum(fit.stations)} stations, "
            f"{sum(fit.edges_found)} edges",
        )

    def _fail(self, status: MeasurementStatus, timer: Timer, detail: str) -> FeatureMeasurement:
        return FeatureMeasurement(status, self.ctx.feature.name, timings_ms=timer.ms, detail=detail)
