"""``nozzle``: the pose of an apogee motor's nozzle (``nozzle``) from the base stereo pair.

1. **Detection** (the first frame, and after a loss): the exit rim's ellipses in each image
   (``rim_ellipses``: Canny at half resolution, the ellipse of the best-supported window
   of each long contour, refitted to the points on it).
2. **Hypotheses** (``rim_hypotheses``): per left × right pair of similar arcs, the exit's
   circle fitted to both arcs' points from each image's two circle poses at the exit's
   radius, the best fits each with its mirror (the other pose the left image allows).
3. **Fit and verification** (``vision.features.nozzle_fit``): the rim, the throat where it
   is seen through the mouth and the cone's two limbs where the cameras are outside the
   cone, sampled to sub-pixel across the edges each hypothesis predicts in both images and
   fitted (five degrees of freedom, Gauss–Newton, robust), twice. A hypothesis is accepted
   when its RMS is under ``MAX_RMS_PX`` (× the noise over the paper's), half the rim's
   stations inlie in each image, and the edges that fix the axis — the limbs where
   predicted, else the throat — inlie in each image: a mirror's limbs and throat fall
   where the images have none. Of the
   accepted, the smallest RMS is the measurement; none accepted, no pose.
4. The next frame starts from the last pose extrapolated at constant velocity (one round of
   sampling and one Gauss–Newton step, no detection); where that fails, the rim is first
   refitted to the images' Canny edges near the prediction (``_regrow``), then detected.

**The roll about the cone's axis is not observable:** flagged (``unobserved``, variance
``UNOBSERVED_VARIANCE_RAD2``), Σ_F reported with x_F along Σ_R1's +z projected on the plane
normal to the axis (the ``ring``'s convention). Σ_Cap (the throat's centre, on the axis) is
then right in position, its roll the convention's.
"""

from __future__ import annotations

from typing import ClassVar

import cv2
import numpy as np

from capturekit.core.camera.conics import ellipse_axes, ellipse_centre, sampson_distance
from capturekit.core.camera.feature_measurement import FeatureMeasurement
from capturekit.core.camera.measurement import MeasurementStatus
from capturekit.core.spatial.frames import FloatArray
from capturekit.core.target.features import capture_in_feature
from capturekit.errors import DegenerateGeometryError
from capturekit.vision.features.axial import axial_measurement, frame_about_axis
from capturekit.vision.features.interface import FeatureContext, register_feature_algorithm
from capturekit.vision.features.nozzle_fit import (
    Edge,
    NozzleFit,
    NozzleModel,
    fit_nozzle,
    sample_edges,
)
from capturekit.vision.features.ring import (
    CANNY,
    MIN_AXIS_RATIO,
    Ellipse,
    _conic,
    _mirror,
    _Rig,
    _same_ellipse,
    _same_pose,
    _thinned,
)
from capturekit.vision.features.ring_fit import (
    EdgePoints,
    RingFit,
    RingModel,
    RingPose,
    fit_ring,
)
from capturekit.vision.features.rounds import best_verified
from capturekit.vision.interface import FrameInfo
from capturekit.vision.pose import Timer

MAX_RANGE_M = 10.0  # the smallest rim ellipse looked for
MAX_RMS_PX = 0.45  # the model's fit, in the paper's noise (× the image's noise over it)
MIN_INLIER_FRACTION = 0.5  # of an edge's usable stations, in each image
MIN_AXIS_STATIONS = 24  # limbs' or throat's inliers, both images: fewer, the axis is not verified
MIN_RIM_INLIERS = 16  # per image
TRACK_WINDOW_PX = 2.5
TRACK_ITERATIONS = 1  # Gauss–Newton steps from the last pose (its Jacobian: the first)
COVARIANCE_INFLATION = 4.0  # the edge points' errors are correlated along the edges
UP_R1 = np.array([0.0, 0.0, 1.0])  # the roll's reference: the images' down direction
NOISE_REFERENCE = 10.0  # grey levels (half resolution): the paper's noise
MIN_ARC_PX = 40  # half-resolution contour points of an elliptic arc
ARC_WINDOW = 48  # contour points of each window an ellipse is tried on
ARC_STEP = 16
MAX_ARC_FIT_PX = 1.5
MAX_PAIR_RMS_PX = 1.0  # an ellipse pair's own fit
MAX_PAIR_FITS = 3  # the best pair fits kept, each with its mirror
PAIR_ITERATIONS = 5
GROW_BANDS_PX = (8.0, 4.0, 2.5)


def rim_ellipses(image: np.ndarray, min_semi_major_px: float) -> tuple[list[Ellipse], FloatArray]:
    """The image's elliptic arcs: Canny at half resolution (a weaker one where the first
    finds none; and in noise above the paper's, the same with blur and thresholds raised,
    ``_canny_sets``), and in each long contour the ellipse of the window of it that most of
    the contour's points lie on, refitted to them — the rim's arcs are joined to the edges
    of the cone's shading inside it, which a whole contour's fit would not survive."""
    h, w = image.shape[:2]
    small = cv2.resize(image, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    out: list[Ellipse] = []
    points = [np.zeros((0, 2))]
    for passes in _canny_sets(small):
        for sigma, low, high in passes:
            edges = cv2.Canny(cv2.GaussianBlur(small, (0, 0), sigma), low, high, L2gradient=True)
            contours, _ = cv2.findContours(edges, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
            found = 0
            for c in contours:
                e = _arc_ellipse(c[:, 0, :].astype(float) * 2.0 + 0.5, min_semi_major_px, (w, h))
                if e is not None and not any(_same_ellipse(e.Q, o.Q) for o in out):
                    out.append(e)
                    found += 1
            if found:
                points.append(np.argwhere(edges)[:, ::-1].astype(float) * 2.0 + 0.5)
                break
    return out, np.concatenate(points)


def canny_points(image: np.ndarray) -> FloatArray:
    """The image's Canny edge pixels (full-resolution coordinates) of the first pass of
    ``_canny_sets``' last set (the noise's)."""
    h, w = image.shape[:2]
    small = cv2.resize(image, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    sigma, low, high = _canny_sets(small)[-1][0]
    edges = cv2.Canny(cv2.GaussianBlur(small, (0, 0), sigma), low, high, L2gradient=True)
    return np.argwhere(edges)[:, ::-1].astype(float) * 2.0 + 0.5


def noise_sigma(image: np.ndarray) -> float:
    """The image noise's σ (grey levels): the robust spread of horizontal neighbours'
    differences (edges are too few to move their median)."""
    d = np.diff(image.astype(np.float32), axis=1)
    return float(1.4826 * np.median(np.abs(d)) / np.sqrt(2.0))


def noise_scale(image: np.ndarray) -> float:
    """The image's noise over the paper's (at least 1), from every 4th row and column at
    full resolution: what the edge points' scatter, and so the fits' RMS, scale with."""
    return max(1.0, noise_sigma(image[::4, ::4]) / (2.0 * NOISE_REFERENCE))


def _canny_sets(small: np.ndarray) -> list[list[tuple[float, float, float]]]:
    """The ring's Canny passes, and where the noise (σ of the half-resolution image) is
    above ``NOISE_REFERENCE`` (the paper's noise gives ~10), the same with the blur and the
    thresholds raised with it: in twice the noise the cone's shading and the noise join the
    rim's contours, which the paper's passes then miss."""
    scale = noise_sigma(small) / NOISE_REFERENCE
    factors = [1.0, scale] if scale > 1.1 else [1.0]
    return [
        [(float(s * np.sqrt(f)), float(lo * f), float(hi * f)) for s, lo, hi in CANNY]
        for f in factors
    ]


def _arc_ellipse(
    pts: np.ndarray, min_semi_major_px: float, size: tuple[int, int]
) -> Ellipse | None:
    """The best-supported ellipse of one contour's points (full resolution), or None."""
    n = len(pts)
    if n < MIN_ARC_PX:
        return None
    starts = range(0, max(n - ARC_WINDOW, 0) + 1, ARC_STEP)
    windows = [slice(0, n)] + [slice(i, i + ARC_WINDOW) for i in starts]
    best: tuple[int, np.ndarray] | None = None
    for win in windows:
        Q = _fit(pts[win])
        if Q is None:
            continue
        inl = np.abs(sampson_distance(Q, pts)) <= MAX_ARC_FIT_PX
        if best is None or inl.sum() > best[0]:
            best = (int(inl.sum()), inl)
    if best is None or best[0] < MIN_ARC_PX:
        return None
    sel = pts[best[1]]
    Q = _fit(sel)
    if Q is None:
        return None
    sel = pts[np.abs(sampson_distance(Q, pts)) <= MAX_ARC_FIT_PX]
    a, b = ellipse_axes(Q)
    if not (
        len(sel) >= MIN_ARC_PX
        and a >= min_semi_major_px
        and b >= MIN_AXIS_RATIO * a
        and a <= 4.0 * max(size)
    ):
        return None
    return Ellipse(Q, sel)


def rim_hypotheses(
    rig: _Rig,
    rim: RingModel,
    left: list[Ellipse],
    right: list[Ellipse],
    edges_uv: tuple[FloatArray, FloatArray],
) -> list[RingPose]:
    """Nozzle poses from the left × right pairs of rim arcs: the exit's inner circle fitted
    to both arcs' points (``ring_fit.fit_ring``) from every start ``_rim_starts`` gives,
    then to every edge point of the images near it (``_grown``: the rest of the rim, in
    other arcs or none); the best fits kept, each with its mirror (the other pose its left
    image allows)."""
    found: list[tuple[float, RingPose]] = []
    for el in left:
        for er in right:
            ul, ur = _thinned(el.uv), _thinned(er.uv)
            edges = [EdgePoints(0, rim.inner_radius, ul, len(ul))]
            edges.append(EdgePoints(1, rim.inner_radius, ur, len(ur)))
            for pose in _rim_starts(rig, rim, el, er):
                fit = fit_ring(rig.cams, rim, edges, pose, iterations=PAIR_ITERATIONS)
                if fit is None or not fit.rms_px <= MAX_PAIR_RMS_PX:
                    continue
                fit = _grown(rig, rim, fit, edges_uv) or fit
                if not any(_same_pose(fit.pose, q) for _, q in found):
                    found.append((fit.rms_px, fit.pose))
    found.sort(key=lambda x: x[0])
    out: list[RingPose] = []
    for _, p in found[:MAX_PAIR_FITS]:
        for q in (p, _mirror(rig, rim, p)):
            if q is not None and not any(_same_pose(q, o) for o in out):
                out.append(q)
    return out


def _grown(
    rig: _Rig, rim: RingModel, fit: RingFit | RingPose, edges_uv: tuple[FloatArray, FloatArray]
) -> RingFit | None:
    """The rim refitted to the images' edge points within ``GROW_BANDS_PX`` of its
    predicted image (from a fit or a pose), band after narrower band (a start some pixels
    off converges)."""
    from capturekit.core.camera.conics import circle_conic

    pose = fit if isinstance(fit, RingPose) else fit.pose
    result: RingFit | None = None
    for band in GROW_BANDS_PX:
        centre = pose.front_centre(rim)
        edges = []
        for k, uv in enumerate(edges_uv):
            Q = circle_conic(rig.cams[k].C, centre, pose.axis, rim.inner_radius)
            near = uv[np.abs(sampson_distance(Q, uv)) < band]
            edges.append(EdgePoints(k, rim.inner_radius, _thinned(near, 160), len(near)))
        result = fit_ring(rig.cams, rim, edges, pose, iterations=3)
        if result is None:
            return None
        pose = result.pose
    return result


def _rim_starts(rig: _Rig, rim: RingModel, el: Ellipse, er: Ellipse) -> list[RingPose]:
    """Starting poses of one pair of arcs: each image's two circle poses at the exit's
    radius (its depth from the arc's size: partial arcs make the ellipses' centres, and so
    their triangulation, unreliable), from similar arcs only."""
    al, ar = ellipse_axes(el.Q)[0], ellipse_axes(er.Q)[0]
    if not (np.isfinite(al) and np.isfinite(ar)) or abs(al / ar - 1.0) > 0.3:
        return []
    if abs(ellipse_centre(el.Q)[1] - ellipse_centre(er.Q)[1]) > 0.3 * max(al, ar):
        return []  # the pair is side by side: the rows of one arc's centre agree
    starts: list[RingPose] = []
    for k, Q in ((0, el.Q), (1, er.Q)):
        try:
            sols = rig.poses(k, Q, relative=True)
        except DegenerateGeometryError:
            continue
        for c, n in sols:
            centre = rig.cams[k].centre + rim.inner_radius * c
            pose = RingPose(centre - rim.lip_height * n, n)
            if not any(_same_pose(pose, q) for q in starts):
                starts.append(pose)
    return starts


def _fit(pts: np.ndarray) -> np.ndarray | None:
    """cv2's direct ellipse fit of full-resolution points, as a conic."""
    if len(pts) < 6:
        return None
    (cx, cy), (d1, d2), angle = cv2.fitEllipseDirect(pts.astype(np.float32))
    if not (np.isfinite(cx) and min(d1, d2) > 0):
        return None
    return _conic(cx, cy, 0.5 * d1, 0.5 * d2, angle)


@register_feature_algorithm("nozzle")
class NozzleAlgorithm:
    """Stereo rim ellipse and cone limbs of an apogee nozzle, tracked from frame to frame
    (see the module's docstring)."""

    KINDS: ClassVar[tuple[str, ...]] = ("nozzle",)

    def __init__(self, ctx: FeatureContext):
        d = ctx.feature.dimensions
        self.ctx = ctx
        self.model = NozzleModel(d.throat_radius, d.exit_radius, d.length, d.wall_thickness)
        self.rim = RingModel(d.exit_radius + d.wall_thickness, d.exit_radius, d.length)
        self.rig = _Rig(ctx)
        self.track: RingPose | None = None
        self.previous: RingPose | None = None
        focal = float(min(ctx.calibration.K_left[0, 0], ctx.calibration.K_right[0, 0]))
        self.min_semi_major_px = focal * d.exit_radius / MAX_RANGE_M
        self.T_feature_from_cap = capture_in_feature(ctx.feature)
        self.max_rms_px = MAX_RMS_PX

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> FeatureMeasurement:
        timer = Timer()
        images = (left, right)
        self.max_rms_px = MAX_RMS_PX * noise_scale(left)
        fit = self._track(images, timer) if self.track is not None else None
        if fit is None:
            self.previous = self.track = None
            found = [rim_ellipses(img, self.min_semi_major_px) for img in images]
            conics = [f[0] for f in found]
            timer.lap("detect")
            if not conics[0] or not conics[1]:
                side = "left" if not conics[0] else "right"
                return self._fail(MeasurementStatus.NOT_RECOGNISED, timer, f"{side}: no ellipse")
            hyps = rim_hypotheses(
                self.rig, self.rim, conics[0], conics[1], (found[0][1], found[1][1])
            )
            timer.lap("hypotheses")
            if not hyps:
                return self._fail(
                    MeasurementStatus.NOT_RECOGNISED, timer, "no left/right ellipses agree"
                )
            fit = self._refine(images, hyps, timer)
            if fit is None:
                return self._fail(
                    MeasurementStatus.DEGENERATE, timer, f"none of {len(hyps)} hypotheses verified"
                )
        self.previous, self.track = self.track, fit.pose
        T = frame_about_axis(fit.pose.origin, fit.pose.axis, UP_R1)
        timer.lap("pose")
        return axial_measurement(
            self.ctx.feature.name,
            T,
            fit.basis,
            COVARIANCE_INFLATION * fit.covariance,
            self.T_feature_from_cap,
            fit.rms_px,
            timer.ms,
            _detail(fit),
        )

    def _track(self, images: tuple[np.ndarray, np.ndarray], timer: Timer) -> NozzleFit | None:
        last, prev = self.track, self.previous
        assert last is not None
        pose = last
        if prev is not None:
            axis = 2.0 * last.axis - prev.axis
            pose = RingPose(2.0 * last.origin - prev.origin, axis / np.linalg.norm(axis))
        return self._refine(images, [pose], timer, tracking=True) or self._regrow(
            images, pose, timer
        )

    def _regrow(
        self, images: tuple[np.ndarray, np.ndarray], pose: RingPose, timer: Timer
    ) -> NozzleFit | None:
        """A lost track's second chance, before a detection: the rim refitted to the
        images' Canny edges near its prediction (``_grown``: a start several pixels off, a
        frame's motion at short range, converges), then the model's fit from there."""
        edges = tuple(canny_points(img) for img in images)
        grown = _grown(self.rig, self.rim, pose, (edges[0], edges[1]))
        timer.lap("regrow")
        if grown is None:
            return None
        return self._refine(images, [grown.pose], timer)

    def _refine(
        self,
        images: tuple[np.ndarray, np.ndarray],
        hyps: list[RingPose],
        timer: Timer,
        tracking: bool = False,
    ) -> NozzleFit | None:
        """The verified hypothesis of the smallest RMS after the rounds of sampling and
        fitting (one, of two Gauss–Newton steps, from the last frame's pose)."""
        rounds = ((TRACK_WINDOW_PX, TRACK_ITERATIONS),) if tracking else ((3.0, 3), (2.0, 3))

        def step(pose: RingPose, window: float, iterations: int) -> NozzleFit | None:
            pts = sample_edges(images, self.rig.cams, self.model, pose, window)
            return fit_nozzle(self.rig.cams, self.model, pts, pose, iterations, not tracking)

        best = best_verified(hyps, rounds, step, self._verified)
        timer.lap("fit")
        return best

    def _verified(self, fit: NozzleFit) -> bool:
        """The fit's RMS, seen from in front, half the rim's stations inlying in each image,
        and the edges that fix the axis (the limbs where sampled, else the throat): in
        each image where they have stations, half of those and ``MIN_AXIS_STATIONS`` / 2
        inlying, and ``MIN_AXIS_STATIONS`` of them over both images."""
        if not fit.rms_px <= self.max_rms_px:
            return False
        rim_centre = fit.pose.origin + self.model.length * fit.pose.axis
        axis_inliers = 0
        for k, cam in enumerate(self.rig.cams):
            if fit.pose.axis @ (cam.centre - rim_centre) <= 0.0:
                return False
            st, inl = fit.stations[k], fit.inliers[k]
            if inl[Edge.RIM] < max(MIN_RIM_INLIERS, MIN_INLIER_FRACTION * st[Edge.RIM]):
                return False
            limbs = [Edge.LIMB_A, Edge.LIMB_B]
            edges = limbs if st[limbs].sum() else [Edge.THROAT]
            for e in edges:
                if st[e] and inl[e] < MIN_INLIER_FRACTION * st[e]:
                    return False
            if st[edges].sum() and inl[edges].sum() < MIN_AXIS_STATIONS // 2:
                return False
            axis_inliers += int(inl[edges].sum())
        return axis_inliers >= MIN_AXIS_STATIONS

    def _fail(self, status: MeasurementStatus, timer: Timer, detail: str) -> FeatureMeasurement:
        return FeatureMeasurement(status, self.ctx.feature.name, timings_ms=timer.ms, detail=detail)


def _detail(fit: NozzleFit) -> str:
    n = fit.inliers.sum(axis=0)
    return (
        f"rim {n[Edge.RIM]}, throat {n[Edge.THROAT]}, limbs "
        f"{n[Edge.LIMB_A] + n[Edge.LIMB_B]} edge points"
    )
