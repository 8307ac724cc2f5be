"""``body_contour``'s detection: where the bus is in both images, and the starting poses of
its model fit.

1. **The bus's region** in each image: the thick bright region — the blurred image above
   Otsu's threshold (or, for a dimly lit bus, a little above the background), opened by a
   disc of ``OPENING`` × its largest inscribed radius, which removes the support's bars, the
   panel's grid lines and the stars. Up to ``MAX_REGIONS`` of the largest such regions per
   image are candidates (the lit panel is one too: the fit's verification rejects it).
2. **Depth**: the left and right regions of a pair lie on the same rows (the rig is
   rectified); their disparity is the shift that best matches the regions' column profiles,
   robust to the parts of the region one image has and the other not.
3. **Attitude**: each attitude of a grid about the expected one (the approach's desired
   relative attitude, ``FeatureContext.R_r1_from_body_prior``; tilts of ±``GRID_DEG`` about
   the image's two axes, the roll about the line of sight from the region's minimum-area
   rectangle) is drawn as the box's lit faces (Lambertian shading from the Sun's direction
   in Σ_R1), centred on the region, and scored by its normalised cross-correlation with the
   image; the best ``KEEP`` are the fit's starts.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.camera.stereo import triangulate
from capturekit.core.spatial.frames import FloatArray
from capturekit.vision.features.contour_model import (
    BoxModel,
    BoxPose,
    face_shading,
    front_faces,
    project,
)
from capturekit.vision.features.ring_fit import Camera

OPENING = 0.4  # of the region's largest inscribed radius
MIN_REGION_PX = 40  # area of a thick region, px²
MAX_REGIONS = 3  # per image and threshold
GRID_DEG = (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)  # tilts about the image axes
REFINE_DEG = (5.0, 2.5)  # the finer searches' steps about the best ones
KEEP = 3  # the best-scoring starts fitted
DISTINCT_DEG = 6.0  # apart from each other
SCORE_PX = 64  # the scoring canvas's larger side
PAD = 0.4  # the canvas's margin round the region, of its size
RANGE_M = (0.5, 80.0)
AREA_BIAS = 1.04  # the lit faces' area over their thick region's (rounded corners, blur)


@dataclass(frozen=True)
class Region:
    contour: np.ndarray  # (n, 1, 2) outline of the thick region
    mask: np.ndarray  # the thick region (uint8 0/1, whole image)
    centroid: FloatArray
    area: float

    def touches_border(self, width: int, height: int, margin: int = 2) -> bool:
        x, y, w, h = cv2.boundingRect(self.contour)
        return bool(
            x <= margin or y <= margin or x + w >= width - margin or y + h >= height - margin
        )


def _thick(mask: np.ndarray) -> list[Region]:
    dist = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
    r = OPENING * float(dist.max())
    if r < 1.5:
        return []
    core = (dist >= r).astype(np.uint8)
    thick = ((cv2.distanceTransform(1 - core, cv2.DIST_L2, 3) <= r) & mask.astype(bool)).astype(
        np.uint8
    )
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(thick)
    order = sorted(range(1, n), key=lambda k: -stats[k, cv2.CC_STAT_AREA])[:MAX_REGIONS]
    out = []
    for k in order:
        if stats[k, cv2.CC_STAT_AREA] < MIN_REGION_PX:
            continue
        m = (labels == k).astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        c = max(contours, key=cv2.contourArea)
        out.append(Region(c, m, np.asarray(centroids[k], float), float(stats[k, 4])))
    return out


def bus_regions(image: np.ndarray) -> list[Region]:
    """The candidate regions of the bus in one image (module doc, step 1)."""
    blur = cv2.GaussianBlur(image, (0, 0), 2.0)
    level, _ = cv2.threshold(blur, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    floor = float(np.median(blur)) + 12.0  # Otsu on a bare background splits its noise
    out: list[Region] = []
    for thr in sorted({max(level, floor), floor}, reverse=True):
        for reg in _thick((blur > thr).astype(np.uint8)):
            if not any(np.linalg.norm(reg.centroid - o.centroid) < 3.0 for o in out):
                out.append(reg)
    return out


def disparity(left: Region, right: Region) -> float | None:
    """The horizontal shift (px) that best matches the regions' column profiles."""
    pl = left.mask.sum(axis=0).astype(float)
    pr = right.mask.sum(axis=0).astype(float)
    if not pl.any() or not pr.any():
        return None
    w = len(pl)
    shifts = np.arange(1, w // 2)
    score = np.array([np.minimum(pl[d:], pr[: w - d]).sum() for d in shifts])
    if score.max() <= 0.5 * min(pl.sum(), pr.sum()):
        return None
    return float(shifts[int(np.argmax(score))])


def region_pairs(left: list[Region], right: list[Region]) -> list[tuple[Region, Region, float]]:
    """The left/right regions that can be one object: on the same rows, of similar size, at
    a positive disparity; (left, right, disparity), the most alike first."""
    out = []
    for a in left:
        for b in right:
            size = float(np.sqrt(a.area))
            if abs(a.centroid[1] - b.centroid[1]) > 4.0 + 0.15 * size:
                continue
            if not 0.6 < a.area / b.area < 1.6:
                continue
            d = disparity(a, b)
            if d is None:
                continue
            out.append((abs(np.log(a.area / b.area)), a, b, d))
    out.sort(key=lambda x: x[0])
    return [(a, b, d) for _, a, b, d in out]


def _rotation(axis: FloatArray, angle: float) -> FloatArray:
    a = np.asarray(axis, float)
    return np.asarray(Rotation.from_rotvec(angle * a / np.linalg.norm(a)).as_matrix())


def _angle_deg(A: FloatArray, B: FloatArray) -> float:
    c = (np.trace(A.T @ B) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _rect_angle(contour: np.ndarray) -> float:
    """The direction (rad, image axes) of one side of the region's minimum-area rectangle."""
    box = cv2.boxPoints(cv2.minAreaRect(contour))
    d = box[1] - box[0]
    return float(np.arctan2(d[1], d[0]))


class StartFinder:
    """The starting poses of the fit for one stereo pair (module doc, steps 2 and 3)."""

    def __init__(self, model: BoxModel, cams: tuple[Camera, Camera], R_prior: FloatArray):
        self.model, self.cams, self.R_prior = model, cams, R_prior

    def starts(
        self, image: np.ndarray, pair: tuple[Region, Region, float], sun: FloatArray | None
    ) -> list[tuple[float, BoxPose]]:
        """The ``KEEP`` best (score, pose) of the attitude grid for one region pair."""
        reg_l, _, d = pair
        cl = reg_l.centroid
        P = triangulate(self.cams[0].C, self.cams[1].C, cl, cl - [d, 0.0])[0]
        O = 0.5 * (self.cams[0].centre + self.cams[1].centre)
        depth = float(np.linalg.norm(P - O))
        if not RANGE_M[0] < depth < RANGE_M[1]:
            return []
        u = (P - O) / depth
        t0 = P + u * float(np.mean(self.model.half))
        R0 = self._rolled(BoxPose(self.R_prior, t0), reg_l, u)
        x, y, w, h = cv2.boundingRect(reg_l.contour)
        canvas = _Canvas(image, (x, y, w, h))
        axes = (np.cross(u, [0.0, 0.0, 1.0]), np.cross(u, [0.0, 1.0, 0.0]), u)

        def scored(abc: tuple[float, float, float]) -> tuple[float, tuple, BoxPose]:
            R = R0
            for ax, deg in zip(axes, abc, strict=True):
                R = _rotation(ax, np.radians(deg)) @ R
            pose = self._sized(self._centred(BoxPose(R, t0), cl, sun), reg_l, sun)
            return canvas.score(self.model, pose, self.cams[0], sun), abc, pose

        found = [scored((a, b, 0.0)) for a in GRID_DEG for b in GRID_DEG]
        for step in REFINE_DEG:  # coarse to fine about the best few
            found.sort(key=lambda x: -x[0])
            best = found[:KEEP]
            seen = {f[1] for f in found}
            for _, (a, b, c), _ in best:
                for da, db, dc in itertools.product((-step, 0.0, step), repeat=3):
                    abc = (a + da, b + db, c + dc)
                    if abc not in seen:
                        seen.add(abc)
                        found.append(scored(abc))
        found.sort(key=lambda x: -x[0])
        kept: list[tuple[float, BoxPose]] = []
        for score, _, pose in found:  # the best, at least DISTINCT_DEG apart
            if all(_angle_deg(pose.R, q.R) >= DISTINCT_DEG for _, q in kept):
                kept.append((score, pose))
            if len(kept) == KEEP:
                break
        return kept

    def _centred(
        self, pose: BoxPose, target_uv: FloatArray, sun: FloatArray | None = None
    ) -> BoxPose:
        """The pose moved across the line of sight so that its lit faces' projected centroid
        lies on the region's."""
        cam = self.cams[0]
        quads = _lit_quads(self.model, pose, cam, sun)
        moments = [cv2.moments(q.astype(np.float32)) for q, _ in quads]
        area = sum(m["m00"] for m in moments)
        if not area > 0.0:
            return pose
        uv_c = np.array([sum(m["m10"] for m in moments), sum(m["m01"] for m in moments)]) / area
        uv_t = project(cam.C, pose.t[None])[0]
        ray0 = pose.t - cam.centre
        back = cam.M_inv @ np.array([*uv_t, 1.0])  # C's scale may be negative
        ray = (cam.M_inv @ np.array([*(uv_t + target_uv - uv_c), 1.0])) * np.sign(
            float(back @ ray0)
        )
        shift = float(np.linalg.norm(ray0)) * ray / np.linalg.norm(ray) - ray0
        return BoxPose(pose.R, pose.t + shift)

    def _sized(self, pose: BoxPose, region: Region, sun: FloatArray | None) -> BoxPose:
        """The pose moved along the line of sight so that its lit faces' projected area is
        the region's (then centred again)."""
        area = lit_area(self.model, pose, self.cams[0], sun)
        if not area > 0.0:
            return pose
        c = self.cams[0].centre
        k = float(np.sqrt(area / (AREA_BIAS * region.area)))
        return self._centred(BoxPose(pose.R, c + (pose.t - c) * k), region.centroid, sun)

    def _rolled(self, pose: BoxPose, region: Region, u: FloatArray) -> FloatArray:
        """The attitude turned about the line of sight ``u`` so that the nearest face's
        edges line up with the region's minimum-area rectangle."""
        cam = self.cams[0]
        best, best_cos = 0, -2.0
        for j, (k, s) in enumerate(self.model.faces):
            c = pose.t + s * self.model.half[k] * pose.R[:, k]
            v = cam.centre - c
            cos = float(s * pose.R[:, k] @ v) / float(np.linalg.norm(v))
            if cos > best_cos:
                best, best_cos = j, cos
        k, s = self.model.faces[best]
        other = (k + 1) % 3
        c = pose.t + s * self.model.half[k] * pose.R[:, k]
        e = self.model.half[other] * pose.R[:, other]
        d = np.diff(project(cam.C, np.stack([c - e, c + e])), axis=0)[0]
        delta = _rect_angle(region.contour) - float(np.arctan2(d[1], d[0]))
        delta = (delta + np.pi / 4) % (np.pi / 2) - np.pi / 4
        return _rotation(u, delta) @ pose.R


def _lit_quads(
    model: BoxModel, pose: BoxPose, cam: Camera, sun: FloatArray | None
) -> list[tuple[FloatArray, float]]:
    """The projected quadrilaterals (4, 2) of the faces the camera sees lit, with shading."""
    front = front_faces(model, pose, cam)
    shade = face_shading(model, pose, sun)
    uv = project(cam.C, model.vertices @ pose.R.T + pose.t)
    out = []
    for j, (k, s) in enumerate(model.faces):
        if front[j] and shade[j] > 0.0:
            idx = np.flatnonzero(np.isclose(model.vertices[:, k], s * model.half[k]))
            out.append((uv[idx[[0, 1, 3, 2]]], float(shade[j])))  # around the face
    return out


def lit_area(model: BoxModel, pose: BoxPose, cam: Camera, sun: FloatArray | None) -> float:
    """The projected area (px²) of the faces the camera sees lit."""
    return float(sum(abs(cv2.contourArea(q.astype(np.float32))) for q, _ in
                     _lit_quads(model, pose, cam, sun)))  # fmt: skip


def photometric_score(
    image: np.ndarray, model: BoxModel, pose: BoxPose, cam: Camera, sun: FloatArray | None
) -> float:
    """The drawn lit faces' normalised cross-correlation with the image around them (the
    check that nothing else bright — a lit panel — is the box's)."""
    quads = _lit_quads(model, pose, cam, sun)
    if not quads:
        return -1.0
    pts = np.vstack([q for q, _ in quads]).astype(np.float32)
    x, y, w, h = cv2.boundingRect(pts)
    return _Canvas(image, (x, y, w, h)).score(model, pose, cam, sun)


class _Canvas:
    """The image around a box (x, y, w, h), at most ``SCORE_PX`` across, for scoring drawn
    poses."""

    def __init__(self, image: np.ndarray, box: tuple[int, int, int, int]):
        x, y, w, h = box
        pad = int(PAD * max(w, h)) + 4
        H, W = image.shape[:2]
        self.x0, self.y0 = max(x - pad, 0), max(y - pad, 0)
        x1, y1 = min(x + w + pad, W), min(y + h + pad, H)
        self.scale = min(1.0, SCORE_PX / max(x1 - self.x0, y1 - self.y0))
        crop = image[self.y0 : y1, self.x0 : x1].astype(np.float32)
        size = (
            max(round((x1 - self.x0) * self.scale), 1),
            max(round((y1 - self.y0) * self.scale), 1),
        )
        small = cv2.resize(crop, size, interpolation=cv2.INTER_AREA)
        self.image = small - small.mean()
        self.norm = float(np.sqrt(np.sum(self.image**2))) or 1.0

    def score(self, model: BoxModel, pose: BoxPose, cam: Camera, sun: FloatArray | None) -> float:
        """Normalised cross-correlation of the drawn lit faces with the image."""
        draw = np.zeros(self.image.shape, np.float32)
        for quad, shade in _lit_quads(model, pose, cam, sun):
            q = (quad - [self.x0, self.y0]) * self.scale
            cv2.fillConvexPoly(draw, np.round(q * 16).astype(np.int32), shade, cv2.LINE_AA, 4)
        draw -= draw.mean()
        n = float(np.sqrt(np.sum(draw**2)))
        return float(np.sum(draw * self.image)) / (n * self.norm) if n > 0 else -1.0
