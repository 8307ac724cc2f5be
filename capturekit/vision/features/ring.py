"""``ring``: the pose of a PAF ring (``paf_ring``) from the base stereo pair.

1. **Detection** (the first frame, and after a loss): each image at half resolution
   (area-averaged, Gaussian blur), Canny, contours; an ellipse is fitted to every contour
   long enough (``cv2.fitEllipseDirect``) and kept when its points lie within 1.5 px of it
   (a weaker Canny where an image has none: a grazing Sun).
2. **Hypotheses**: for each left × right pair of ellipses of similar size, the centre is
   triangulated from the ellipses' centres, the radius their size gives labels them the
   lip's outer or inner edge (both, where the arcs are too short to tell), and the circle is
   fitted to the two contours' own points (Gauss–Newton, both images at once) from each
   image's two circle poses (``core.camera.conics.circle_poses``: the two-fold ambiguity of
   a circle's image) and from facing the cameras. The best fits are kept, each with its
   mirror — the other pose the left image allows — since at long range the stereo baseline
   alone barely tells them apart.
3. **Fit** (``vision.features.ring_fit``): the front face's two edges sampled to sub-pixel
   across the ellipses each hypothesis predicts in both images, the lip's walls kept out of
   the search, the five observable degrees of freedom fitted to them (Gauss–Newton on
   Sampson distances), twice; the hypothesis with the smallest RMS, under ``MAX_RMS_PX``
   with half its stations inlying in each image, is the measurement (a mirror's walls and
   second edge do not fit: its RMS is several times the true pose's). The next frame starts
   from it, extrapolated at constant velocity (tracking: one round, no detection).

The roll about the ring's axis is not observable from a circle: the measurement flags it
(``FeatureMeasurement.unobserved``, variance ``UNOBSERVED_VARIANCE_RAD2``) and reports Σ_F
with x_F along the projection of Σ_R1's +z (the images' down direction) on the ring's plane
(Σ_R1's +y where the axis is along z). Σ_Cap follows at that roll: a point of the lip. A bus
feature that would fix the roll is not used yet.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np

from capturekit.core.camera.conics import (
    circle_poses,
    ellipse_axes,
    ellipse_centre,
    sampson_distance,
)
from capturekit.core.camera.feature_measurement import (
    UNOBSERVED_VARIANCE_RAD2,
    FeatureMeasurement,
)
from capturekit.core.camera.measurement import MeasurementStatus
from capturekit.core.spatial.frames import FloatArray, cross3, transform
from capturekit.core.target.features import capture_in_feature
from capturekit.errors import DegenerateGeometryError
from capturekit.vision.features.interface import FeatureContext, register_feature_algorithm
from capturekit.vision.features.ring_fit import (
    Camera,
    EdgePoints,
    RingFit,
    RingModel,
    RingPose,
    fit_ring,
    sample_edges,
)
from capturekit.vision.features.rounds import best_verified
from capturekit.vision.interface import FrameInfo
from capturekit.vision.pose import Timer

MIN_CONTOUR_PX = 24  # points of a half-resolution contour worth an ellipse
MAX_FIT_PX = 1.5  # RMS distance of a contour's points from its ellipse
MIN_AXIS_RATIO = 0.15  # the ring seen up to 81° from its axis
MAX_RANGE_M = 12.0  # the smallest ellipse looked for: the inner edge at this range
CANNY = ((1.0, 20, 50), (1.6, 10, 30))  # (Gaussian σ, thresholds) at half resolution, in turn
MAX_RADIUS_ERROR = 0.15  # the ellipses' radius against the edge's, relative (partial arcs)
MAX_PAIR_FITS = 3  # the best pair fits kept, each with its mirror
MAX_PAIR_RMS_PX = 1.0  # an ellipse pair's own fit
PAIR_POINTS = 64  # of each contour, in the pair's own fit
PAIR_ITERATIONS = 5
MAX_RMS_PX = 0.35  # the model's fit
TRACK_WINDOW_PX = 2.5  # the search across the last frame's edges
MIN_INLIER_FRACTION = 0.5  # of the usable stations, in each image
COVARIANCE_INFLATION = 4.0  # the edge points' errors are correlated along the edge


@dataclass(frozen=True)
class Ellipse:
    """An elliptic edge of an image: its conic (pixels) and its sub-pixel edge points."""

    Q: FloatArray
    uv: FloatArray


def ellipse_conics(image: np.ndarray, min_semi_major_px: float) -> list[Ellipse]:
    """The image's elliptic contours: an ellipse through each long contour of the Canny
    edges at half resolution, kept where the contour lies within 1.5 px of it."""
    h, w = image.shape[:2]
    small = cv2.resize(image, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    out: list[Ellipse] = []
    for sigma, low, high in CANNY:  # a weaker edge only where no ellipse was found
        edges = cv2.Canny(cv2.GaussianBlur(small, (0, 0), sigma), low, high, L2gradient=True)
        contours, _ = cv2.findContours(edges, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        out = _elliptic(image, contours, min_semi_major_px)
        if out:
            break
    return out


def _elliptic(
    image: np.ndarray, contours: Sequence[np.ndarray], min_semi_major_px: float
) -> list[Ellipse]:
    """The contours an ellipse fits (and is large enough for)."""
    h, w = image.shape[:2]
    out: list[Ellipse] = []
    for c in contours:
        if len(c) < MIN_CONTOUR_PX:
            continue
        (cx, cy), (d1, d2), angle = cv2.fitEllipseDirect(c)
        if not (np.isfinite(cx) and min(d1, d2) > 0 and max(d1, d2) >= min_semi_major_px):
            continue
        Q = _conic(2.0 * cx + 0.5, 2.0 * cy + 0.5, d1, d2, angle)
        pts = c[:, 0, :].astype(float) * 2.0 + 0.5
        if float(np.sqrt(np.mean(sampson_distance(Q, pts) ** 2))) > MAX_FIT_PX:
            continue
        refined = Ellipse(Q, pts)
        a, b = ellipse_axes(refined.Q)
        if not (a >= min_semi_major_px and b >= MIN_AXIS_RATIO * a and a <= 4.0 * max(w, h)):
            continue
        if not any(_same_ellipse(refined.Q, e.Q) for e in out):
            out.append(refined)
    return out


def _conic(cx: float, cy: float, d1: float, d2: float, angle_deg: float) -> FloatArray:
    """The conic of cv2's rotated rectangle (centre, full axes at half resolution, angle)."""
    a, b = d1, d2  # full-resolution semi-axes: half of twice the half-resolution axes
    t = np.radians(angle_deg)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    M = R @ np.diag([1.0 / a**2, 1.0 / b**2]) @ R.T
    c = np.array([cx, cy])
    Q = np.zeros((3, 3))
    Q[:2, :2] = M
    Q[:2, 2] = Q[2, :2] = -M @ c
    Q[2, 2] = c @ M @ c - 1.0
    return Q / np.linalg.norm(Q)


def _same_ellipse(Q1: FloatArray, Q2: FloatArray, tol_px: float = 2.0) -> bool:
    c1, c2 = ellipse_centre(Q1), ellipse_centre(Q2)
    return bool(
        np.linalg.norm(c1 - c2) < tol_px
        and np.allclose(ellipse_axes(Q1), ellipse_axes(Q2), atol=tol_px)
    )


class _Rig:
    """The calibrated pair as two cameras: C for the fit, K and the optical frames for the
    circle's poses."""

    def __init__(self, ctx: FeatureContext):
        cal = ctx.calibration
        self.cams = (Camera.from_projection(cal.C_left), Camera.from_projection(cal.C_right))
        self.K = (np.asarray(cal.K_left), np.asarray(cal.K_right))
        self.T = (np.asarray(cal.T_r1_from_left), np.asarray(cal.T_r1_from_right))

    def poses(
        self, k: int, Q: FloatArray, relative: bool = False
    ) -> list[tuple[FloatArray, FloatArray]]:
        """The unit-radius circle's (centre, normal) candidates of image k, in Σ_R1 (the
        centre relative to the camera's with ``relative``)."""
        R, t = self.T[k][:3, :3], self.T[k][:3, 3]
        shift = 0.0 if relative else t
        return [(R @ c + shift, R @ n) for c, n in circle_poses(Q, self.K[k], 1.0)]


def hypotheses(
    rig: _Rig, model: RingModel, left: list[Ellipse], right: list[Ellipse]
) -> list[RingPose]:
    """Ring poses from the left × right pairs of ellipses that agree (see the module): each
    pair's circle fitted to its own edge points (a wide basin: the points do not move) from
    each image's two circle poses and from facing the cameras; the best fits, and the
    mirror of each (the other pose its left image allows), for the model's fit to decide."""
    found: list[tuple[float, RingPose]] = []
    for el, er in itertools.product(left, right):
        ul, ur = _thinned(el.uv), _thinned(er.uv)
        for radius, pose in _pair_starts(rig, model, el, er):
            edges = [EdgePoints(0, radius, ul, len(ul)), EdgePoints(1, radius, ur, len(ur))]
            fit = fit_ring(rig.cams, model, edges, pose, iterations=PAIR_ITERATIONS)
            if fit is None or not fit.rms_px <= MAX_PAIR_RMS_PX:
                continue
            if not any(_same_pose(fit.pose, q) for _, q in found):
                found.append((fit.rms_px, fit.pose))
    found.sort(key=lambda x: x[0])
    out: list[RingPose] = []
    for _, p in found[:MAX_PAIR_FITS]:
        for q in (p, _mirror(rig, model, p)):
            if q is not None and not any(_same_pose(q, o) for o in out):
                out.append(q)
    return out


def _thinned(uv: FloatArray, count: int = PAIR_POINTS) -> FloatArray:
    """At most ``count`` of a contour's points, evenly spaced along it."""
    return uv if len(uv) <= count else uv[np.linspace(0, len(uv) - 1, count).astype(int)]


def _mirror(rig: _Rig, model: RingModel, pose: RingPose) -> RingPose | None:
    """The other pose of the front face's outer circle that the left image allows."""
    from capturekit.core.camera.conics import circle_conic

    centre = pose.front_centre(model)
    Q = circle_conic(rig.cams[0].C, centre, pose.axis, model.outer_radius)
    try:
        sols = [(c * model.outer_radius, n) for c, n in rig.poses(0, Q, relative=True)]
    except DegenerateGeometryError:
        return None
    O = rig.cams[0].centre
    c, n = min(sols, key=lambda s: float(s[1] @ pose.axis))
    if float(n @ pose.axis) > np.cos(np.radians(2.0)):
        return None  # seen along its axis: one pose
    c = O + c
    return RingPose(c - model.lip_height * n, n)


def _pair_starts(
    rig: _Rig, model: RingModel, el: Ellipse, er: Ellipse
) -> list[tuple[float, RingPose]]:
    """The (edge radius, pose) starts of one left/right pair of ellipses: the centre
    triangulated from the ellipses' centres, the radius from the ellipses' size matched to
    the lip's outer or inner edge (both where they cannot be told apart), and the normals
    of each image's two circle poses and of facing the cameras."""
    from capturekit.core.camera.stereo import triangulate

    cl, cr = ellipse_centre(el.Q), ellipse_centre(er.Q)
    al, ar = ellipse_axes(el.Q)[0], ellipse_axes(er.Q)[0]
    if not (np.isfinite(al) and np.isfinite(ar)) or abs(al / ar - 1.0) > 0.25:
        return []
    C_l, C_r = rig.cams[0].C, rig.cams[1].C
    centre = triangulate(C_l, C_r, cl, cr)[0]
    O_l = rig.cams[0].centre
    depth = float(np.linalg.norm(centre - O_l))
    if not 0.3 < depth < 3.0 * MAX_RANGE_M:
        return []
    r_est = 0.5 * (al + ar) * depth / float(rig.K[0][0, 0])
    normals = [-(centre - O_l) / depth]
    for k, Q in ((0, el.Q), (1, er.Q)):
        try:
            normals += [n for _, n in rig.poses(k, Q)]
        except DegenerateGeometryError:
            continue
    starts: list[RingPose] = []
    for n in normals:
        if not any(float(n @ p.axis) > np.cos(np.radians(10.0)) for p in starts):
            starts.append(RingPose(centre - model.lip_height * n, n))
    return [
        (radius, pose)
        for radius in (model.outer_radius, model.inner_radius)
        if abs(r_est / radius - 1.0) <= MAX_RADIUS_ERROR
        for pose in starts
    ]


def _same_pose(a: RingPose, b: RingPose) -> bool:
    return bool(
        np.linalg.norm(a.origin - b.origin) < 0.01 and a.axis @ b.axis > np.cos(np.radians(1.0))
    )


@register_feature_algorithm("ring")
class RingAlgorithm:
    """Stereo ellipse fitting of a PAF ring's lip, tracked from frame to frame (see the
    module's docstring)."""

    KINDS: ClassVar[tuple[str, ...]] = ("paf_ring",)

    def __init__(self, ctx: FeatureContext):
        d = ctx.feature.dimensions
        self.ctx = ctx
        self.model = RingModel(d.outer_radius, d.inner_radius, d.lip_height)
        self.rig = _Rig(ctx)
        self.track: RingPose | None = None  # the last frame's pose
        self.previous: RingPose | None = None  # the one before
        focal = float(min(ctx.calibration.K_left[0, 0], ctx.calibration.K_right[0, 0]))
        self.min_semi_major_px = focal * self.model.inner_radius / MAX_RANGE_M
        T_cap = capture_in_feature(ctx.feature)
        self.T_feature_from_cap = T_cap

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> FeatureMeasurement:
        timer = Timer()
        images = (left, right)
        fit = self._track(images, timer) if self.track is not None else None
        if fit is None:
            self._forget()
            conics = [ellipse_conics(img, self.min_semi_major_px) for img in (left, right)]
            timer.lap("detect")
            if not conics[0] or not conics[1]:
                side = "left" if not conics[0] else "right"
                return self._fail(MeasurementStatus.NOT_RECOGNISED, timer, f"{side}: no ellipse")
            hyps = hypotheses(self.rig, self.model, *conics)
            timer.lap("hypotheses")
            if not hyps:
                return self._fail(
                    MeasurementStatus.NOT_RECOGNISED, timer, "no left/right ellipses agree"
                )
            fit = self._refine(images, hyps, timer)
            if fit is None:
                return self._fail(
                    MeasurementStatus.DEGENERATE, timer, f"none of {len(hyps)} hypotheses fit"
                )
        self.previous, self.track = self.track, fit.pose
        return self._measurement(fit, timer)

    def _forget(self) -> None:
        self.previous = self.track = None

    def _track(self, images: tuple[np.ndarray, np.ndarray], timer: Timer) -> RingFit | None:
        """The fit from the last frames' poses, extrapolated at constant velocity: one
        quick round, else the two of a detection, from the prediction."""
        last, prev = self.track, self.previous
        assert last is not None
        pose = last
        if prev is not None:
            axis = 2.0 * last.axis - prev.axis
            pose = RingPose(2.0 * last.origin - prev.origin, axis / np.linalg.norm(axis))
        return self._refine(images, [pose], timer, tracking=True) or self._refine(
            images, [pose], timer
        )

    def _refine(
        self,
        images: tuple[np.ndarray, np.ndarray],
        hyps: list[RingPose],
        timer: Timer,
        tracking: bool = False,
    ) -> RingFit | None:
        """The best-fitting hypothesis after two rounds of sampling and fitting (one, of
        two Gauss–Newton steps, from the last frame's pose)."""
        rounds = ((TRACK_WINDOW_PX, 2),) if tracking else ((3.0, 3), (2.0, 3))

        def step(pose: RingPose, window: float, iterations: int) -> RingFit | None:
            edges = sample_edges(images, self.rig.cams, self.model, pose, window)
            return fit_ring(self.rig.cams, self.model, edges, pose, iterations, not tracking)

        best = best_verified(hyps, rounds, step, self._plausible)
        timer.lap("fit")
        return best

    def _plausible(self, fit: RingFit) -> bool:
        if not fit.rms_px <= MAX_RMS_PX:
            return False
        for k, cam in enumerate(self.rig.cams):
            if fit.inliers[k] < max(24, MIN_INLIER_FRACTION * fit.stations[k]):
                return False
            if fit.pose.axis @ (cam.centre - fit.pose.origin) <= 0.0:  # seen from behind
                return False
        return True

    def _measurement(self, fit: RingFit, timer: Timer) -> FeatureMeasurement:
        z = fit.pose.axis
        ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
        x = ref - (ref @ z) * z
        x /= np.linalg.norm(x)
        y = cross3(z, x)
        T = transform(np.column_stack([x, y, z]), fit.pose.origin)
        # The fit's tilts are along its basis (a, b); as rotations about x_F and y_F:
        # a tilt t·e moves z by ω × z with ω = z × e · t.
        a, b = fit.basis
        G = np.zeros((6, 5))
        G[:3, :3] = np.eye(3)
        for j, e in ((3, a), (4, b)):
            omega = cross3(z, e)
            G[3, j], G[4, j] = omega @ x, omega @ y
        cov = COVARIANCE_INFLATION * (G @ fit.covariance @ G.T)
        cov[5, :] = cov[:, 5] = 0.0
        cov[5, 5] = UNOBSERVED_VARIANCE_RAD2
        T_cap = (
            T @ self.T_feature_from_cap
            if self.T_feature_from_cap is not None
            else np.full((4, 4), np.nan)
        )
        timer.lap("pose")
        return FeatureMeasurement(
            MeasurementStatus.OK,
            self.ctx.feature.name,
            T,
            T_cap,
            cov,
            (False, False, True),
            fit.rms_px,
            timer.ms,
            f"{sum(fit.inliers)} edge points",
        )

    def _fail(self, status: MeasurementStatus, timer: Timer, detail: str) -> FeatureMeasurement:
        return FeatureMeasurement(status, self.ctx.feature.name, timings_ms=timer.ms, detail=detail)
