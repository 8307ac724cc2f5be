"""``boom``: the pose of a cylindrical boom (``boom``) from the base stereo pair.

1. **Detection** (the first frame, and after a loss): in each image, straight segments of
   the Canny edges (``cv2.HoughLinesP``), paired where two run parallel a rod's width
   apart — a strip, its mid-line the axis's image.
2. **Hypotheses**: each left strip with each right one on the same rows: the planes through
   each camera's centre and its strip's mid-line meet in the axis (a boom along the stereo
   baseline has its two planes alike: no axis); kept where the strips' widths agree with
   the boom's diameter at that range. The strip's ends that are not an image's border are
   the boom's root or its tip: each reading, with the axis's direction that follows, is
   a hypothesis of Σ_F (the origin at the root).
3. **Fit and verification** (``vision.features.boom_fit``): the two limbs and the ends in
   view sampled to sub-pixel across the edges each hypothesis predicts in both images, the
   five degrees of freedom fitted (Gauss–Newton, robust), twice. Accepted when the RMS is
   under ``MAX_RMS_PX``, half of each limb's stations inlie in each image, every end it
   puts in view is found there, and at least one end is, the rod not going on past them,
   and the pose's 1σ within ``MAX_POSITION_STD_M`` and ``MAX_AXIS_STD_DEG`` (a boom along
   the stereo baseline is not). The axis's direction (which end
   is the root) is the bus's: the root stands on the bus, whose box is drawn about the
   axis at every roll (``ROLL_STEPS``) and its outline sought in the images
   (``bus_support``); the direction whose outline is found best, by ``MIN_BUS_MARGIN``,
   wins. No end in view, or the bus not seen to tell the direction: no pose.
4. The next frame starts from the last pose extrapolated at constant velocity (one round of
   sampling and fitting; the direction kept).

**The roll about the boom's axis is not observable from the rod** (flagged ``unobserved``;
the bus's outline tells the direction but is not fitted for the roll). Σ_F is reported with
x_F towards the stereo rig's centre, projected on the plane normal to the axis: the boom's
default Σ_Cap (o = −x_F) then has the gripper coming from the chaser's side.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

import cv2
import numpy as np

from capturekit.core.camera.feature_measurement import FeatureMeasurement
from capturekit.core.camera.measurement import MeasurementStatus
from capturekit.core.spatial.frames import FloatArray
from capturekit.core.target.features import capture_in_feature
from capturekit.vision.features.axial import axial_measurement, frame_about_axis
from capturekit.vision.features.boom_fit import (
    END_REACH_PX,
    BoomFit,
    BoomModel,
    Edge,
    fit_boom,
    goes_on,
    sample_edges,
    with_ends,
)
from capturekit.vision.features.interface import FeatureContext, register_feature_algorithm
from capturekit.vision.features.nozzle import noise_scale
from capturekit.vision.features.ring import _Rig
from capturekit.vision.features.ring_fit import RingPose, _project
from capturekit.vision.features.rounds import refine_in_rounds
from capturekit.vision.interface import FrameInfo
from capturekit.vision.pose import Timer

MIN_SEGMENT_PX = 30  # a Hough segment's length
MAX_PARALLEL_DEG = 3.0  # a strip's two limbs
MIN_RANGE_M, MAX_RANGE_M = 0.5, 10.0
WIDTH_RATIO = (0.3, 1.7)  # the strip's width against the diameter's at the axis's range (a strip
# may be the lit half of the rod only, its edges the lit limb and the terminator)
BORDER_PX = 6.0  # a strip's end this close to the border is the image's, not the boom's
MAX_STRIPS = 8  # per image, the strongest bars
BOOM_CANNY = ((1.5, 40, 100), (2.0, 30, 80))  # (Gaussian σ, thresholds), in turn
MAX_SEGMENTS = 80  # the longest Hough segments paired
REFIT_PX = 1.5
MIN_BAR_CONTRAST = 8.0  # grey levels
MAX_RMS_PX = 0.8  # in the paper's noise (× the image's over it): the shaded rod's limb
# points scatter more than a flat face's edges
MAX_INSET_PX, MAX_INSET_M = 0.3, 0.003  # the limbs' inset: px plus m at the range
MIN_INLIER_FRACTION = 0.5
MIN_LIMB_STATIONS = 10
MAX_GOES_ON = 0.4  # boom_fit.goes_on: the bar contrast past an end over that inside
MIN_SECTOR_FRACTION = 0.3  # of a stretch's limb stations (both limbs) inlying
TRACK_WINDOW_PX = 2.5
COVARIANCE_INFLATION = 4.0
# A pose this uncertain (1σ, the reported covariance) is no measurement: a boom near the
# stereo baseline's direction has its two tangent planes alike, its depth along it weak.
MAX_POSITION_STD_M = 0.015
MAX_AXIS_STD_DEG = 0.45
ROLL_STEPS = 36
BUS_STATIONS = 12  # per edge of the bus's outline
BUS_CONTRAST = 12.0  # grey levels across an edge of the bus's outline
BUS_TOLERANCE_PX = 1.5  # of the edge from where the pose and roll put it
MIN_BUS_SUPPORT = 0.4  # of the outline's edges in view, found
MIN_BUS_MARGIN = 0.25  # over the other direction's best


@dataclass(frozen=True)
class Strip:
    """Two parallel edge segments a rod's width apart: the mid-line's ends (pixels) and
    the width (px)."""

    a: FloatArray
    b: FloatArray
    width_px: float


def strips(image: np.ndarray, max_width_px: float) -> list[Strip]:
    """The image's strips: pairs of Hough segments of its Canny edges running parallel
    a rod's width apart, kept where the strip is a bar — its middle brighter, or darker,
    than both its sides by ``MIN_BAR_CONTRAST`` — the strongest bars first."""
    smooth = cv2.GaussianBlur(image, (0, 0), 1.0).astype(np.float32)
    scale = noise_scale(image)  # blur and thresholds raised with the noise
    for sigma0, low0, high0 in BOOM_CANNY:  # a smoother pass only where the first finds none
        sigma, low, high = sigma0 * np.sqrt(scale), low0 * scale, high0 * scale
        edges = cv2.Canny(cv2.GaussianBlur(image, (0, 0), sigma), low, high, L2gradient=True)
        found = cv2.HoughLinesP(
            edges, 1, np.pi / 360, threshold=30, minLineLength=MIN_SEGMENT_PX, maxLineGap=4
        )
        out = (
            []
            if found is None
            else _strips(_refitted(found.reshape(-1, 4).astype(float), edges), smooth, max_width_px)
        )
        if out:
            break
    return out


def _refitted(segs: FloatArray, edges: np.ndarray) -> FloatArray:
    """Each Hough segment refitted (total least squares) to the edge pixels within
    ``REFIT_PX`` of it along its stretch: its direction to a fraction of a degree."""
    ys, xs = np.nonzero(edges)
    pix = np.column_stack([xs, ys]).astype(float)
    out = segs.copy()
    for k, (x1, y1, x2, y2) in enumerate(segs):
        p, q = np.array([x1, y1]), np.array([x2, y2])
        length = float(np.hypot(*(q - p)))
        if length < 1.0:
            continue
        u = (q - p) / length
        n = np.array([-u[1], u[0]])
        rel = pix - p
        t, d = rel @ u, rel @ n
        near = (np.abs(d) <= REFIT_PX) & (t >= -2.0) & (t <= length + 2.0)
        if near.sum() < 10:
            continue
        pts = pix[near]
        c = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
        v = vt[0] if vt[0] @ u >= 0 else -vt[0]
        ts = (pts - c) @ v
        out[k] = np.concatenate([c + ts.min() * v, c + ts.max() * v])
    return out


def _strips(segs: FloatArray, smooth: np.ndarray, max_width_px: float) -> list[Strip]:
    """The bars among the pairs of segments, strongest first."""
    lengths = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    order = np.argsort(-lengths)[:MAX_SEGMENTS]
    segs, lengths = segs[order], lengths[order]
    p, q = segs[:, :2], segs[:, 2:]
    u = (q - p) / lengths[:, None]
    n = np.column_stack([-u[:, 1], u[:, 0]])
    i, j = np.triu_indices(len(segs), 1)
    parallel = np.abs(np.sum(u[i] * u[j], axis=1)) >= np.cos(np.radians(MAX_PARALLEL_DEG))
    mid_j = 0.5 * (p[j] + q[j])
    width = np.abs(np.sum((mid_j - p[i]) * n[i], axis=1))
    cand = np.flatnonzero(parallel & (width >= 1.5) & (width <= max_width_px))
    scored: list[tuple[float, Strip]] = []
    for c in cand:
        strip = _pair(segs[i[c]], segs[j[c]])
        if strip is None:
            continue
        bar = _bar_contrast(smooth, strip)
        if bar >= MIN_BAR_CONTRAST and not any(_same_strip(strip, o) for _, o in scored):
            scored.append((bar * float(np.hypot(*(strip.b - strip.a))), strip))
    scored.sort(key=lambda x: -x[0])
    return [st for _, st in scored[:MAX_STRIPS]]


def _pair(s1: FloatArray, s2: FloatArray) -> Strip | None:
    """The strip of two parallel segments, over the stretch they run side by side (half
    the shorter at least), or None."""
    p1, q1, p2, q2 = s1[:2], s1[2:], s2[:2], s2[2:]
    d1, d2 = q1 - p1, q2 - p2
    l1, l2 = float(np.hypot(*d1)), float(np.hypot(*d2))
    u1 = d1 / l1
    n = np.array([-u1[1], u1[0]])
    width = abs(float((0.5 * (p2 + q2) - p1) @ n))
    t = [float((x - p1) @ u1) for x in (p2, q2)]
    lo, hi = max(0.0, min(t)), min(l1, max(t))
    if hi - lo < 0.5 * min(l1, l2):
        return None
    off = 0.5 * float((0.5 * (p2 + q2) - p1) @ n)
    return Strip(p1 + lo * u1 + off * n, p1 + hi * u1 + off * n, width)


def _bar_contrast(smooth: np.ndarray, s: Strip) -> float:
    """How much the strip's middle stands out from both its sides (grey levels, the
    smaller of the two differences; 0 unless both have one sign), along its length."""
    d = (s.b - s.a) / max(float(np.hypot(*(s.b - s.a))), 1e-9)
    n = np.array([-d[1], d[0]])
    t = np.linspace(0.1, 0.9, 16)[:, None]
    line = s.a[None, :] + t * (s.b - s.a)[None, :]
    side = 0.5 * s.width_px + 2.0
    vals = []
    for off in (0.0, side, -side):
        xy = (line + off * n).astype(np.float32)
        v = cv2.remap(
            smooth, xy[:, :1], xy[:, 1:], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        vals.append(float(np.mean(v)))
    a, b = vals[0] - vals[1], vals[0] - vals[2]
    return min(abs(a), abs(b)) if a * b > 0 else 0.0


def _same_strip(s: Strip, o: Strip) -> bool:
    d = (o.b - o.a) / max(float(np.hypot(*(o.b - o.a))), 1e-9)
    n = np.array([-d[1], d[0]])
    return bool(abs(float((s.a - o.a) @ n)) < 2.0 and abs(float((s.b - o.a) @ n)) < 2.0)


def _plane(cam_M_inv: FloatArray, s: Strip) -> FloatArray:
    """The unit normal of the plane through the camera's centre and the strip's mid-line."""
    ra = cam_M_inv @ np.array([s.a[0], s.a[1], 1.0])
    rb = cam_M_inv @ np.array([s.b[0], s.b[1], 1.0])
    n = np.cross(ra, rb)
    return np.asarray(n / np.linalg.norm(n))


@register_feature_algorithm("boom")
class BoomAlgorithm:
    """The limbs and ends of a cylindrical boom in both images, tracked from frame to frame
    (see the module's docstring)."""

    KINDS: ClassVar[tuple[str, ...]] = ("boom",)

    def __init__(self, ctx: FeatureContext):
        d = ctx.feature.dimensions
        self.ctx = ctx
        self.model = BoomModel(0.5 * d.diameter, d.length)
        self.rig = _Rig(ctx)
        self.focal = float(min(ctx.calibration.K_left[0, 0], ctx.calibration.K_right[0, 0]))
        self.track: RingPose | None = None
        self.previous: RingPose | None = None
        self.T_feature_from_cap = capture_in_feature(ctx.feature)
        self.max_rms_px = MAX_RMS_PX
        h = 0.5 * np.asarray(ctx.body_size_xyz, float)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        T_feature_from_body = np.linalg.inv(ctx.T_body_from_feature)
        self.bus_corners_f = (corners * h) @ T_feature_from_body[:3, :3].T + T_feature_from_body[
            :3, 3
        ]

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> FeatureMeasurement:
        timer = Timer()
        images = (left, right)
        self.max_rms_px = MAX_RMS_PX * noise_scale(left)
        fit = self._track(images, timer) if self.track is not None else None
        if fit is None:
            self.previous = self.track = None
            max_width = self.focal * 2.0 * self.model.radius / MIN_RANGE_M
            found = [strips(img, max_width) for img in images]
            timer.lap("detect")
            if not found[0] or not found[1]:
                side = "left" if not found[0] else "right"
                return self._fail(MeasurementStatus.NOT_RECOGNISED, timer, f"{side}: no rod")
            hyps = self._hypotheses(images, found[0], found[1])
            timer.lap("hypotheses")
            if not hyps:
                return self._fail(
                    MeasurementStatus.NOT_RECOGNISED, timer, "no left/right rods agree"
                )
            fits = [f for f in (self._refine(images, h) for h in hyps) if f is not None]
            timer.lap("fit")
            if not fits:
                return self._fail(
                    MeasurementStatus.DEGENERATE,
                    timer,
                    f"none of {len(hyps)} hypotheses verified (an end of the boom in view?)",
                )
            fit, why = self._direction(images, fits)
            timer.lap("bus")
            if fit is None:
                return self._fail(MeasurementStatus.DEGENERATE, timer, why)
        std = np.sqrt(np.diag(COVARIANCE_INFLATION * fit.covariance))
        if std[:3].max() > MAX_POSITION_STD_M or np.degrees(std[3:].max()) > MAX_AXIS_STD_DEG:
            self.previous = self.track = None
            return self._fail(
                MeasurementStatus.DEGENERATE,
                timer,
                f"the boom's axis poorly observed (1σ {1e3 * std[:3].max():.1f} mm, "
                f"{np.degrees(std[3:].max()):.2f}°: along the stereo baseline?)",
            )
        self.previous, self.track = self.track, fit.pose
        centre = fit.pose.origin + 0.5 * self.model.length * fit.pose.axis
        rig = 0.5 * (self.rig.cams[0].centre + self.rig.cams[1].centre)
        T = frame_about_axis(fit.pose.origin, fit.pose.axis, rig - centre)
        timer.lap("pose")
        n = fit.inliers.sum(axis=0)
        return axial_measurement(
            self.ctx.feature.name,
            T,
            fit.basis,
            COVARIANCE_INFLATION * fit.covariance,
            self.T_feature_from_cap,
            fit.rms_px,
            timer.ms,
            f"limbs {n[Edge.LIMB_A] + n[Edge.LIMB_B]}, root {n[Edge.ROOT]}, "
            f"tip {n[Edge.TIP]} edge points",
        )

    def _track(self, images: tuple[np.ndarray, np.ndarray], timer: Timer) -> BoomFit | None:
        last, prev = self.track, self.previous
        assert last is not None
        pose = last
        if prev is not None:
            axis = 2.0 * last.axis - prev.axis
            pose = RingPose(2.0 * last.origin - prev.origin, axis / np.linalg.norm(axis))
        fit = self._refine(images, pose, tracking=True) or self._refine(images, pose)
        timer.lap("fit")
        return fit

    def _hypotheses(
        self, images: tuple[np.ndarray, np.ndarray], left: list[Strip], right: list[Strip]
    ) -> list[RingPose]:
        """Σ_F from each agreeing left/right pair of strips: the axis the planes of their
        mid-lines meet in, the root or the tip at each end of the strip not at a border."""
        out: list[RingPose] = []
        h, w = images[0].shape[:2]
        for sl in left:
            for sr in right:
                axis_line = self._axis(sl, sr)
                if axis_line is None:
                    continue
                point, u = axis_line
                for end in (sl.a, sl.b):
                    if not _inside(end, (w, h), BORDER_PX):
                        continue
                    s_end = self._along(point, u, end)
                    s_other = self._along(point, u, sl.b if end is sl.a else sl.a)
                    v = u if s_other > s_end else -u  # along the strip from this end
                    P = point + s_end * u
                    for pose in (RingPose(P, v), RingPose(P + self.model.length * v, -v)):
                        if not any(_same(pose, o) for o in out):
                            out.append(pose)
        return out

    def _axis(self, sl: Strip, sr: Strip) -> tuple[FloatArray, FloatArray] | None:
        """The axis (a point, a unit direction) from a left and a right strip, or None."""
        if (
            min(sl.a[1], sl.b[1]) > max(sr.a[1], sr.b[1]) + 2.0
            or min(sr.a[1], sr.b[1]) > max(sl.a[1], sl.b[1]) + 2.0
        ):
            return None  # not on the same rows
        cams = self.rig.cams
        nl, nr = _plane(cams[0].M_inv, sl), _plane(cams[1].M_inv, sr)
        u = np.cross(nl, nr)
        if np.linalg.norm(u) < np.sin(np.radians(2.0)):
            return None  # the boom along the baseline: the planes alike
        u /= np.linalg.norm(u)
        # The axis's point nearest the rig's centre: on both planes.
        A = np.stack([nl, nr, u])
        mid = 0.5 * (cams[0].centre + cams[1].centre)
        b = np.array([nl @ cams[0].centre, nr @ cams[1].centre, u @ mid])
        point = np.linalg.solve(A, b)
        dist = float(np.linalg.norm(np.cross(point - cams[0].centre, u)))
        if not MIN_RANGE_M <= dist <= MAX_RANGE_M:
            return None
        expected = self.focal * 2.0 * self.model.radius / dist
        if not WIDTH_RATIO[0] <= sl.width_px / expected <= WIDTH_RATIO[1]:
            return None
        if (point - cams[0].centre) @ self.rig.T[0][:3, 2] <= 0.0:
            return None  # behind the cameras
        return point, u

    def _along(self, point: FloatArray, u: FloatArray, uv: FloatArray) -> float:
        """The axis coordinate (from ``point`` along ``u``) nearest the left ray through
        pixel ``uv``."""
        cam = self.rig.cams[0]
        r = cam.M_inv @ np.array([uv[0], uv[1], 1.0])
        r /= np.linalg.norm(r)
        w0 = point - cam.centre
        b = float(u @ r)
        denom = 1.0 - b * b
        if denom < 1e-9:
            return 0.0
        return float((b * (w0 @ r) - (w0 @ u)) / denom)

    def _refine(
        self, images: tuple[np.ndarray, np.ndarray], pose: RingPose, tracking: bool = False
    ) -> BoomFit | None:
        """Rounds of sampling and fitting from ``pose``; from a detection's hypothesis, the
        limbs alone first, then the end found along the axis's image (``locate_end``: a
        strip's ends are a Hough segment's, some pixels off)."""
        if not tracking:
            start = self._start(images, pose)
            if start is None:
                return None
            pose = start
        rounds = ((TRACK_WINDOW_PX, 2),) if tracking else ((3.0, 3), (3.0, 3))

        def step(pose: RingPose, window: float, iterations: int) -> BoomFit | None:
            pts = sample_edges(images, self.rig.cams, self.model, pose, window)
            return fit_boom(self.rig.cams, self.model, pts, pose, iterations, not tracking)

        fit = refine_in_rounds(pose, rounds, step)
        if fit is None or not self._verified(fit):
            return None
        if goes_on(images, self.rig.cams, self.model, fit.pose) > MAX_GOES_ON:
            return None  # the rod goes on past an end: it is not where the boom ends
        return fit

    def _start(self, images: tuple[np.ndarray, np.ndarray], pose: RingPose) -> RingPose | None:
        """A hypothesis's axis fitted to the limbs alone, then to the limbs and the ends
        found within ``END_REACH_PX`` along its image (a strip's ends are a Hough
        segment's, some pixels off)."""
        pts = sample_edges(images, self.rig.cams, self.model, pose, 3.0)
        limbs = pts.edge <= Edge.LIMB_B
        pts = replace(
            pts,
            uv=pts.uv[limbs],
            camera=pts.camera[limbs],
            edge=pts.edge[limbs],
            sector=pts.sector[limbs],
        )
        fit = fit_boom(self.rig.cams, self.model, pts, pose, 3)
        if fit is None:
            return None
        ends = with_ends(images, self.rig.cams, self.model, fit.pose, pts, END_REACH_PX)
        if not np.any(ends.edge >= Edge.ROOT):
            return None
        fit = fit_boom(self.rig.cams, self.model, ends, fit.pose, 3)
        return None if fit is None else fit.pose

    def _verified(self, fit: BoomFit) -> bool:
        """RMS and inset; in each image a limb half inlying and every stretch of the rod
        in view with its edges; the tip found where it is predicted in view (the root,
        against the bus, may not show); the tip found, or the root in both images."""
        # The inset: a fraction of a pixel, or a few mm of the width (the support's 40 mm
        # bars, taken for a 30 mm boom, need 5 mm a side).
        range_m = float(
            np.linalg.norm(
                fit.pose.origin + 0.5 * self.model.length * fit.pose.axis - self.rig.cams[0].centre
            )
        )
        max_inset = MAX_INSET_PX + MAX_INSET_M * self.focal / max(range_m, 0.1)
        if not (fit.rms_px <= self.max_rms_px and abs(fit.inset_px) <= max_inset):
            return False
        tips = roots = 0
        for k in range(len(self.rig.cams)):
            st, inl = fit.stations[k], fit.inliers[k]
            if not any(
                st[e] >= MIN_LIMB_STATIONS and inl[e] >= MIN_INLIER_FRACTION * st[e]
                for e in (Edge.LIMB_A, Edge.LIMB_B)
            ):
                return False
            if st[Edge.TIP] and not inl[Edge.TIP]:
                return False
            # The rod all along: its stretches in view have their edges, those of its free
            # half all, two in three over all (near the root the rod may be seen against
            # the bus as bright as it); a shorter rod or a bar leaves the boom it is taken
            # for without edges along a stretch.
            sec_st, sec_in = fit.sector_stations[k], fit.sector_inliers[k]
            seen = sec_st >= 8
            good = seen & (sec_in >= MIN_SECTOR_FRACTION * 0.5 * sec_st)  # of one limb's
            half = len(sec_st) // 2
            if np.any(seen[half:] & ~good[half:]) or good.sum() < (2 * seen.sum()) / 3:
                return False
            tips += int(inl[Edge.TIP] > 0)
            roots += int(inl[Edge.ROOT] > 0)
        # The tip, or the root in both images (against the bus one image may show a step
        # where the rod crosses the bus's outline).
        return tips > 0 or roots == len(self.rig.cams)

    def _direction(
        self, images: tuple[np.ndarray, np.ndarray], fits: list[BoomFit]
    ) -> tuple[BoomFit | None, str]:
        """Of the verified fits, the one whose bus is seen best; then that fit reversed
        (the root at its tip, which the rod alone cannot tell) refitted if its bus is seen
        better by ``MIN_BUS_MARGIN``; the winner's by that margin over the other way, else
        None and why."""
        scored = sorted(((bus_support(self, images, f.pose), f) for f in fits), key=lambda x: -x[0])
        score, best = scored[0]
        p = best.pose
        flipped = RingPose(p.origin + self.model.length * p.axis, -p.axis)
        other = bus_support(self, images, flipped)
        if other >= score + MIN_BUS_MARGIN:
            refit = self._refine(images, flipped)
            if refit is None:
                return None, "the boom's direction: its bus says the other way, not verified"
            score, other, best = other, score, refit
        if score < MIN_BUS_SUPPORT:
            return None, f"the boom's direction: its bus not seen ({score:.2f} of its outline)"
        if score < other + MIN_BUS_MARGIN:
            return None, f"the boom's direction: the bus fits both ways ({score:.2f}, {other:.2f})"
        return best, ""

    def _fail(self, status: MeasurementStatus, timer: Timer, detail: str) -> FeatureMeasurement:
        return FeatureMeasurement(status, self.ctx.feature.name, timings_ms=timer.ms, detail=detail)


def _inside(uv: FloatArray, size: tuple[int, int], margin: float) -> bool:
    return bool(margin < uv[0] < size[0] - 1 - margin and margin < uv[1] < size[1] - 1 - margin)


def _same(a: RingPose, b: RingPose) -> bool:
    return bool(
        np.linalg.norm(a.origin - b.origin) < 0.03 and a.axis @ b.axis > np.cos(np.radians(3.0))
    )


def bus_support(alg: BoomAlgorithm, images: tuple[np.ndarray, np.ndarray], pose: RingPose) -> float:
    """The best fraction, over ``ROLL_STEPS`` rolls about the boom's axis, of the bus box's
    outline edges in view in both images (half their ``BUS_STATIONS`` stations in view)
    found where that roll puts them (``_edge_found``); 0 where too little is in view."""
    z = pose.axis
    x0 = np.cross(z, [1.0, 0.0, 0.0])
    if np.linalg.norm(x0) < 0.1:
        x0 = np.cross(z, [0.0, 1.0, 0.0])
    x0 /= np.linalg.norm(x0)
    y0 = np.cross(z, x0)
    h, w = images[0].shape[:2]
    best = 0.0
    for r in range(ROLL_STEPS):
        t = 2.0 * np.pi * r / ROLL_STEPS
        R = np.column_stack([np.cos(t) * x0 + np.sin(t) * y0, -np.sin(t) * x0 + np.cos(t) * y0, z])
        P = alg.bus_corners_f @ R.T + pose.origin
        found = total = 0
        for k, cam in enumerate(alg.rig.cams):
            for uv, n in _outline(_project(cam.C, P), (w, h)):
                total += 1
                found += int(_edge_found(images[k], uv, n))
        if total >= 2:
            best = max(best, found / total)
    return best


def _edge_found(image: np.ndarray, uv: FloatArray, n: FloatArray) -> bool:
    """Whether one of the bus's outline edges is where predicted: the image's profiles
    across its stations (``n`` outward), averaged along it, step by ``BUS_CONTRAST`` grey
    levels or more (the means 1–4 px either side) at their steepest, within
    ``BUS_TOLERANCE_PX`` of the prediction — a straight edge there, not a boundary crossing
    it or the bus's inside."""
    off = np.arange(-6.0, 6.01, 0.5)
    xy = (uv[:, None, :] + off[None, :, None] * n[None, None, :]).reshape(-1, 2)
    xy = xy.astype(np.float32)
    v = cv2.remap(image, xy[:, :1], xy[:, 1:], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = v.reshape(len(uv), len(off)).astype(float).mean(axis=0)
    grad = np.abs(np.gradient(prof))
    k = int(np.argmax(grad))
    if abs(off[k]) > BUS_TOLERANCE_PX:
        return False
    inner = prof[(off >= off[k] - 4.0) & (off <= off[k] - 1.0)]
    outer = prof[(off >= off[k] + 1.0) & (off <= off[k] + 4.0)]
    return bool(len(inner) and len(outer) and abs(inner.mean() - outer.mean()) >= BUS_CONTRAST)


def _outline(uv: FloatArray, size: tuple[int, int]) -> list[tuple[FloatArray, FloatArray]]:
    """The edges of the convex outline of projected corners with at least
    ``BUS_STATIONS`` / 2 of their stations inside the image: (stations, outward normal)."""
    hull = cv2.convexHull(uv.astype(np.float32))[:, 0, :].astype(float)
    out = []
    t = (np.arange(BUS_STATIONS) + 0.5) / BUS_STATIONS * 0.8 + 0.1
    centre = hull.mean(axis=0)
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        d = b - a
        length = float(np.hypot(*d))
        if length < 20.0:
            continue
        n = np.array([d[1], -d[0]]) / length
        n = n if n @ (a - centre) > 0 else -n
        p = a + t[:, None] * d
        keep = np.array([_inside(q, size, 8.0) for q in p])
        if keep.sum() >= BUS_STATIONS // 2:
            out.append((p[keep], n))
    return out
