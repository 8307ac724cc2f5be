"""The boom's model fit: sub-pixel points on its limbs and ends in both images, and the
stereo fit of its five observable degrees of freedom to them.

A cylinder of radius ρ about the axis A + s·z (Σ_F's origin A at the root, s from 0 to the
length) images, in a camera of centre O, as two **limbs**: the generators where the planes
through O tangent to the cylinder touch it, at the radial directions
(ρ/D) e₁ ± √(1 − ρ²/D²) e₂ (e₁ towards O from the axis, D the distance from O to the axis,
e₂ = z × e₁). The **ends** are its end caps' silhouettes: the point of each cap's circle
farthest along the axis's image beyond that end. Limb points are searched across the
predicted limbs (never past the middle between them), end points along the axis's image.
Residuals: limb points' distances from their limbs' lines, end points' distances along the
axis's image from the predicted end; the fit moves the origin (3) and tilts the axis (2)
(Gauss–Newton on numerical derivatives, robust). Without an end in view the position
along the axis is not observed (the fit damps it; the algorithm reports no pose).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import cv2
import numpy as np

from capturekit.core.camera.conics import plane_basis
from capturekit.core.spatial.frames import FloatArray
from capturekit.vision.features.ring_fit import (
    OFFSETS,
    Camera,
    RingPose,
    _canvas,
    _project,
    edge_offsets,
)

LIMB_STATIONS = 48  # per limb and image, over the part of the boom in view
LIMB_SECTORS = 6  # along each limb, each its own polarity (the background changes)
CAP_POINTS = 16
MIN_END_PX = 2.5  # an end closer than this and 4 px to an image's border is not sampled
LIMB_INSIDE_PX = 1.0  # how far inside a limb its search reaches
END_REACH_PX = 30.0  # a detection's search for the ends along the axis's image
END_MARGIN_PX = 1.0  # beyond the limbs' window, the ends' search
END_MIN_STEP = 15.0  # grey levels between the means of the 4 px either side of an end
BEYOND_LENGTH = 0.15  # of the length: the stretches past the ends checked for more rod
INSET_PRIOR_PX = 0.7  # the limbs' inset: 0 ± this (where one limb shows, it is weakly fitted)
_CAP_PHI = np.linspace(0.0, 2.0 * np.pi, CAP_POINTS, endpoint=False)
_LIMB_T = np.linspace(0.03, 0.97, LIMB_STATIONS)


class Edge(IntEnum):
    LIMB_A = 0
    LIMB_B = 1
    ROOT = 2  # s = 0
    TIP = 3  # s = length


@dataclass(frozen=True)
class BoomModel:
    radius: float
    length: float


@dataclass(frozen=True)
class BoomPoints:
    uv: FloatArray  # (N, 2)
    camera: np.ndarray
    edge: np.ndarray
    stations: np.ndarray  # (cameras, 4) usable stations per edge
    sector: np.ndarray  # (N,) a limb point's stretch along the boom (LIMB_SECTORS), or -1
    sector_stations: np.ndarray  # (cameras, LIMB_SECTORS) usable limb stations, both limbs


@dataclass(frozen=True)
class BoomFit:
    pose: RingPose  # origin: the root's centre; axis: z_F
    covariance: FloatArray  # 5×5: origin (Σ_R1), tilt along basis[0], basis[1] (rad)
    basis: tuple[FloatArray, FloatArray]
    rms_px: float
    inliers: np.ndarray  # (cameras, 4)
    stations: np.ndarray  # (cameras, 4)
    sector_inliers: np.ndarray  # (cameras, LIMB_SECTORS), both limbs
    sector_stations: np.ndarray  # (cameras, LIMB_SECTORS)
    inset_px: float = 0.0  # the limbs' edges inside the silhouette (fit_boom)


def limb_generators(
    cam: Camera, model: BoomModel, origins: FloatArray, axes: FloatArray
) -> FloatArray:
    """(V, 2, 3): the radial offsets (ρ·g) of the two limbs of V poses in one camera."""
    w = cam.centre[None, :] - origins
    perp = w - np.sum(w * axes, axis=1)[:, None] * axes
    D = np.maximum(np.linalg.norm(perp, axis=1), 1.001 * model.radius)
    e1 = perp / D[:, None]
    e2 = np.cross(axes, e1)
    c = model.radius / D
    s = np.sqrt(1.0 - c * c)
    return np.stack(
        [model.radius * (c[:, None] * e1 + sign * s[:, None] * e2) for sign in (1.0, -1.0)],
        axis=1,
    )


def _end_point(
    cam: Camera, model: BoomModel, centre: FloatArray, axis: FloatArray, outward: FloatArray
) -> FloatArray:
    """The cap circle's point (pixels) farthest along ``outward`` (the axis's image
    direction beyond the end)."""
    u, v = plane_basis(axis)
    ring = centre + model.radius * (np.cos(_CAP_PHI)[:, None] * u + np.sin(_CAP_PHI)[:, None] * v)
    uv = _project(cam.C, ring)
    return np.asarray(uv[np.argmax(uv @ outward)])


def _axis_image(
    cam: Camera, pose: RingPose, model: BoomModel
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The root's and the tip's axis points in the image, and the unit image direction
    from root to tip."""
    a, b = _project(cam.C, np.stack([pose.origin, pose.origin + model.length * pose.axis]))
    d = b - a
    return a, b, d / max(float(np.hypot(*d)), 1e-12)


def _clip(
    a: FloatArray, b: FloatArray, size: tuple[int, int], margin: float
) -> tuple[float, float]:
    """The fractions [t0, t1] of the segment a→b inside the image (t0 > t1: none)."""
    t0, t1 = 0.0, 1.0
    d = b - a
    for k, hi in ((0, size[0] - 1 - margin), (1, size[1] - 1 - margin)):
        for bound, sign in ((margin, 1.0), (hi, -1.0)):
            if abs(d[k]) < 1e-12:
                if sign * (a[k] - bound) < 0:
                    return 1.0, 0.0
                continue
            t = (bound - a[k]) / d[k]
            if sign * d[k] > 0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
    return t0, t1


def _in_image(uv: FloatArray, size: tuple[int, int], margin: float) -> bool:
    return bool(margin < uv[0] < size[0] - 1 - margin and margin < uv[1] < size[1] - 1 - margin)


def sample_edges(
    images: tuple[np.ndarray, ...],
    cams: tuple[Camera, ...],
    model: BoomModel,
    pose: RingPose,
    window_px: float,
) -> BoomPoints:
    """The limbs' and the ends' points in each image near where ``pose`` predicts them."""
    h, w = images[0].shape[:2]
    size, margin = (w, h), OFFSETS[-1] + 3.0
    parts: list[tuple[FloatArray, FloatArray, FloatArray, np.ndarray, int, int, np.ndarray]] = []
    for k, cam in enumerate(cams):
        g = limb_generators(cam, model, pose.origin[None], pose.axis[None])[0]
        ends = [
            _project(
                cam.C, np.stack([pose.origin + gj, pose.origin + model.length * pose.axis + gj])
            )
            for gj in g
        ]
        gap = min(float(np.hypot(*(ends[0][i] - ends[1][i]))) for i in range(2))
        half = min(window_px, 0.45 * gap)
        g0 = k * (2 * LIMB_SECTORS + 2)
        for j, (a, b) in enumerate(ends):
            t0, t1 = _clip(a, b, size, margin)
            if t1 - t0 <= 0.05:
                continue
            t = t0 + _LIMB_T * (t1 - t0)
            d = (b - a) / max(float(np.hypot(*(b - a))), 1e-12)
            uv = a[None, :] + t[:, None] * (b - a)[None, :]
            n = np.array([-d[1], d[0]])
            n = n if n @ (a - ends[1 - j][0]) >= 0 else -n  # away from the other limb
            # The search from 1 px inside the limb to ``half`` outside: inside lies the
            # terminator of the rod's shading, stronger than a dark limb against space.
            uv = uv + 0.5 * (half - LIMB_INSIDE_PX) * n
            sector = (np.arange(LIMB_STATIONS) * LIMB_SECTORS) // LIMB_STATIONS
            search = np.full(LIMB_STATIONS, 0.5 * (half + LIMB_INSIDE_PX))
            parts.append(
                (
                    uv,
                    np.repeat(n[None], LIMB_STATIONS, 0),
                    search,
                    g0 + j * LIMB_SECTORS + sector,
                    k,
                    Edge.LIMB_A + j,
                    sector,
                )
            )
    pts = _search(images, parts, len(cams))
    return with_ends(images, cams, model, pose, pts, window_px + END_MARGIN_PX)


def with_ends(
    images: tuple[np.ndarray, ...],
    cams: tuple[Camera, ...],
    model: BoomModel,
    pose: RingPose,
    pts: BoomPoints,
    reach_px: float,
) -> BoomPoints:
    """``pts`` and the ends in view: each the strongest step of the image along the axis's
    image within ``reach_px`` of the predicted end (``end_step``), where it is one."""
    h, w = images[0].shape[:2]
    uvs, cams_of, edges = [pts.uv], [pts.camera], [pts.edge]
    counts = pts.stations.copy()
    for k, cam in enumerate(cams):
        _, _, d = _axis_image(cam, pose, model)
        g = limb_generators(cam, model, pose.origin[None], pose.axis[None])[0]
        a, b = _project(cam.C, pose.origin[None] + g)
        half_px = 0.25 * float(np.hypot(*(a - b)))  # half the rod's half-width
        for e, centre, out in (
            (Edge.ROOT, pose.origin, -d),
            (Edge.TIP, pose.origin + model.length * pose.axis, d),
        ):
            p = _end_point(cam, model, centre, pose.axis, out)
            if not _in_image(p, (w, h), MIN_END_PX + 4.0):
                continue  # (its search runs on to the border, replicated there)
            counts[k, e] += 1
            found = end_step(images[k], p, out, max(half_px, 1.0), reach_px)
            if found is not None:
                uvs.append(found[None])
                cams_of.append(np.array([k]))
                edges.append(np.array([int(e)]))
    n_new = sum(len(u) for u in uvs) - len(pts.uv)
    return BoomPoints(
        np.concatenate(uvs),
        np.concatenate(cams_of),
        np.concatenate(edges),
        counts,
        np.concatenate([pts.sector, np.full(n_new, -1)]),
        pts.sector_stations,
    )


def end_step(
    image: np.ndarray, p: FloatArray, out: FloatArray, half_width_px: float, reach_px: float
) -> FloatArray | None:
    """The rod's end near pixel ``p`` (``out``: the axis's image direction beyond it): the
    strongest step between the means of 4 px along the axis either side, over three
    profiles across the rod's middle, within ``reach_px``; None below ``END_MIN_STEP``."""
    t = np.arange(-reach_px - 4.0, reach_px + 4.01, 0.5)
    across = np.array([-out[1], out[0]])
    prof = np.zeros(len(t))
    for a in (-0.5, 0.0, 0.5):
        xy = (p[None, :] + t[:, None] * out[None, :] + a * half_width_px * across).astype(
            np.float32
        )
        prof += cv2.remap(
            image, xy[:, :1], xy[:, 1:], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )[:, 0]
    prof /= 3.0
    k = 8  # samples: 4 px
    c = np.cumsum(np.concatenate([[0.0], prof]))
    idx = np.arange(k, len(prof) - k)
    step = (c[idx] - c[idx - k]) / k - (c[idx + k] - c[idx]) / k
    if not len(step):
        return None
    best = int(np.argmax(np.abs(step)))
    if abs(step[best]) < END_MIN_STEP:
        return None
    return np.asarray(p + float(t[idx[best]]) * out)


def _search(
    images: tuple[np.ndarray, ...],
    parts: list[tuple[FloatArray, FloatArray, FloatArray, np.ndarray, int, int, np.ndarray]],
    n_cams: int,
) -> BoomPoints:
    counts = np.zeros((n_cams, len(Edge)), int)
    sectors = np.zeros((n_cams, LIMB_SECTORS), int)
    z = np.zeros(0, int)
    empty = BoomPoints(np.zeros((0, 2)), z, z, counts, z, sectors)
    if not parts:
        return empty
    uv = np.concatenate([p[0] for p in parts])
    nrm = np.concatenate([p[1] for p in parts])
    half = np.minimum(np.concatenate([p[2] for p in parts]), OFFSETS[-1] - 1.0)
    group = np.concatenate([p[3] for p in parts])
    cam = np.concatenate([np.full(len(p[0]), p[4]) for p in parts])
    edge = np.concatenate([np.full(len(p[0]), int(p[5])) for p in parts])
    sector = np.concatenate([p[6] for p in parts])
    use = half >= 1.0
    if not use.any():
        return empty
    canvas, shifts = _canvas(
        images, [uv[use & (cam == k)] for k in range(n_cams)], OFFSETS[-1] + 3.0
    )
    shift = np.stack([shifts[k] for k in cam])
    offset, ok = edge_offsets(canvas, (uv + shift)[use], nrm[use], half[use], group[use])
    np.add.at(counts, (cam[use], edge[use]), 1)
    limb = use & (sector >= 0)
    np.add.at(sectors, (cam[limb], sector[limb]), 1)
    src = np.flatnonzero(use)[ok]
    pts = uv[src] + offset[ok, None] * nrm[src]
    return BoomPoints(pts, cam[src], edge[src], counts, sector[src], sectors)


def _variants(
    pose: RingPose, basis: tuple[FloatArray, FloatArray], steps: FloatArray
) -> tuple[FloatArray, FloatArray]:
    origins = np.repeat(pose.origin[None], 6, axis=0)
    axes = np.repeat(pose.axis[None], 6, axis=0)
    origins[1:4] += np.diag(steps[:3])
    axes[4] += steps[3] * basis[0]
    axes[5] += steps[4] * basis[1]
    return origins, axes / np.linalg.norm(axes, axis=1, keepdims=True)


def residuals(
    cams: tuple[Camera, ...],
    model: BoomModel,
    pts: BoomPoints,
    origins: FloatArray,
    axes: FloatArray,
) -> FloatArray:
    """(V, N) distances (px) of the points from their edges at V poses."""
    out = np.zeros((len(origins), len(pts.uv)))
    for k, cam in enumerate(cams):
        mine = pts.camera == k
        if not mine.any():
            continue
        g = limb_generators(cam, model, origins, axes)
        starts = [_project(cam.C, origins + g[:, j]) for j in range(2)]
        for j in range(2):
            sel = mine & (pts.edge == Edge.LIMB_A + j)
            if not sel.any():
                continue
            a = starts[j]
            b = _project(cam.C, origins + model.length * axes + g[:, j])
            d = b - a
            n = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
            # Outwards: away from the other limb (the distance positive outside the rod).
            n *= np.sign(np.sum(n * (a - starts[1 - j]), axis=1))[:, None]
            out[:, sel] = np.sum((pts.uv[sel][None] - a[:, None]) * n[:, None], axis=2)
        for e in (Edge.ROOT, Edge.TIP):
            sel = mine & (pts.edge == e)
            if not sel.any():
                continue
            for v in range(len(origins)):
                pose = RingPose(origins[v], axes[v])
                _, _, d = _axis_image(cam, pose, model)
                outward = d if e == Edge.TIP else -d
                centre = origins[v] + (model.length * axes[v] if e == Edge.TIP else 0.0)
                p = _end_point(cam, model, centre, axes[v], outward)
                out[v, sel] = (pts.uv[sel] - p) @ outward
    return out


def fit_boom(
    cams: tuple[Camera, ...],
    model: BoomModel,
    pts: BoomPoints,
    pose: RingPose,
    iterations: int = 3,
    refresh_jacobian: bool = True,
    inset_px: float = 0.0,
) -> BoomFit | None:
    """Gauss–Newton on the root's centre, the axis's tilt and the limbs' inset (damped
    along the axis, which only the ends observe); None without enough points.

    The inset: the shaded rod darkens towards its limbs, so its edges are found inside
    its silhouette by a fraction of a pixel to a pixel or two; one parameter for both
    limbs in both images (px, positive inwards) takes it up, with a prior 0 ±
    ``INSET_PRIOR_PX`` (where only one limb shows, the inset and the range trade)."""
    n_pts = len(pts.uv)
    if n_pts < 12:
        return None
    steps = np.full(5, 1e-6)
    limb = (pts.edge <= Edge.LIMB_B).astype(float)
    keep = np.ones(n_pts, bool)
    basis = plane_basis(pose.axis)
    J: FloatArray | None = None
    for it in range(iterations + 1):
        if J is None or refresh_jacobian:
            d = residuals(cams, model, pts, *_variants(pose, basis, steps))
            r, J = d[0], np.column_stack([((d[1:] - d[0]) / steps[:, None]).T, limb])
        else:
            r = residuals(cams, model, pts, pose.origin[None], pose.axis[None])[0]
        assert J is not None
        r = r + inset_px * limb
        if it > 0:
            a = np.abs(r)
            kept = a[keep]
            mad = float(np.partition(kept, len(kept) // 2)[len(kept) // 2])
            keep = a <= max(3.0 * 1.4826 * mad, 0.25)
        if keep.sum() < 12:
            return None
        Jk = J[keep]
        N = Jk.T @ Jk
        N[:3, :3] += 1e-6 * np.trace(N) * np.outer(pose.axis, pose.axis)  # the axial damping
        N[5, 5] += 1.0 / INSET_PRIOR_PX**2  # the inset's prior: 0 ± INSET_PRIOR_PX
        try:
            N_inv = np.linalg.inv(N)
        except np.linalg.LinAlgError:
            return None
        if it == iterations:
            break
        g = Jk.T @ r[keep]
        g[5] += inset_px / INSET_PRIOR_PX**2
        delta = -N_inv @ g
        axis = pose.axis + delta[3] * basis[0] + delta[4] * basis[1]
        pose = RingPose(pose.origin + delta[:3], axis / np.linalg.norm(axis))
        inset_px += float(delta[5])
        if refresh_jacobian:
            basis = plane_basis(pose.axis)
    dof = max(int(keep.sum()) - 6, 1)
    sigma2 = float(np.sum(r[keep] ** 2) / dof)
    inl = np.zeros((len(cams), len(Edge)), int)
    np.add.at(inl, (pts.camera[keep], pts.edge[keep]), 1)
    sec = np.zeros((len(cams), LIMB_SECTORS), int)
    on = keep & (pts.sector >= 0)
    np.add.at(sec, (pts.camera[on], pts.sector[on]), 1)
    return BoomFit(
        pose,
        np.asarray(sigma2 * N_inv[:5, :5], float),
        basis,
        float(np.sqrt(sigma2)),
        inl,
        pts.stations,
        sec,
        pts.sector_stations,
        inset_px,
    )


def goes_on(
    images: tuple[np.ndarray, ...], cams: tuple[Camera, ...], model: BoomModel, pose: RingPose
) -> float:
    """How much the rod seems to go on past its ends: in each image, for each end with a
    stretch of ``BEYOND_LENGTH`` of the length beyond it in view, the bar contrast there
    (the axis's image against both sides of the rod, ``bar_contrast``) over the rod's own
    just inside that end; the largest ratio (0 where none can be measured). A rod that
    ends there has none beyond; the middle of a rod, as much beyond as inside."""
    h, w = images[0].shape[:2]
    worst = 0.0
    for k, cam in enumerate(cams):
        g = limb_generators(cam, model, pose.origin[None], pose.axis[None])[0]
        a, b = _project(cam.C, pose.origin[None] + g)
        half = 0.5 * float(np.hypot(*(a - b)))
        stretches = (
            ((0.02, 0.02 + BEYOND_LENGTH), (-BEYOND_LENGTH, -0.02)),
            ((0.98 - BEYOND_LENGTH, 0.98), (1.02, 1.02 + BEYOND_LENGTH)),
        )
        for inside, beyond in stretches:
            c = [
                bar_contrast(images[k], cam, model, pose, s, half, (w, h)) for s in (inside, beyond)
            ]
            if c[0] is None or c[1] is None or abs(c[0]) < END_MIN_STEP:
                continue
            worst = max(worst, abs(c[1] / c[0]))  # in front of the bus, maybe darker
    return worst


def bar_contrast(
    image: np.ndarray,
    cam: Camera,
    model: BoomModel,
    pose: RingPose,
    stretch: tuple[float, float],
    half_px: float,
    size: tuple[int, int],
) -> float | None:
    """The mean of the axis's image over a stretch (fractions of the length) less that of
    both sides 2 px out from the limbs (None: under 8 of its 16 stations in view)."""
    s = np.linspace(stretch[0], stretch[1], 16)
    X = pose.origin[None] + (s * model.length)[:, None] * pose.axis[None]
    uv = _project(cam.C, X)
    d = uv[-1] - uv[0]
    n = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-12)
    inside = np.array([_in_image(q, size, half_px + 6.0) for q in uv])
    if inside.sum() < 8:
        return None
    uv = uv[inside]
    vals = []
    for off in (0.0, half_px + 2.0, -half_px - 2.0):
        xy = (uv + off * n).astype(np.float32)
        vals.append(float(np.mean(cv2.remap(image, xy[:, :1], xy[:, 1:], cv2.INTER_LINEAR))))
    return vals[0] - 0.5 * (vals[1] + vals[2])
