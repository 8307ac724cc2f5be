"""The apogee nozzle's model fit: sub-pixel edge points across the cone's predicted edges in
both images, and the stereo fit of its five observable degrees of freedom to them.

Three kinds of edge are predicted from a pose (Σ_F's origin at the throat's centre, z_F the
cone's axis towards the exit):

- the **rim**: the exit's inner circle (``exit_radius`` at z_F = ``length``), between the rim's
  face and the cone's inside, always in view from in front of the exit plane; sampled in
  sectors, each with its own edge polarity (the inside's shading turns round the cone);
- the **throat**: the circle closing the cone at z_F = 0, where the ray to it passes
  through the mouth (the cone's inside is convex: nothing else hides it);
- the **limbs**: where the camera lies outside the outer cone (its axis seen more than the
  cone's half-angle off the line of sight), the two generators whose tangent planes contain
  the optical centre outline the near wall's outside: two image lines tangent to the rim's
  and the throat's images. They fix the axis's direction where the rim alone leaves it
  two-fold (the circle's mirror pose predicts them elsewhere).

The fit (Gauss–Newton on numerical derivatives, robust: points beyond 3 robust σ dropped)
moves the throat's centre (3) and tilts the axis (2); rim and throat points by their
Sampson distances to the projected circles, limb points by their distances to the
projected limbs. The roll about the axis changes none of these.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from capturekit.core.camera.conics import plane_basis
from capturekit.core.spatial.frames import FloatArray
from capturekit.vision.features.ring_fit import (
    OFFSETS,
    Camera,
    RingPose,
    _canvas,
    _project,
    _sampson,
    circle_conics,
    edge_offsets,
)

RIM_STATIONS = 96  # per image
RIM_SECTORS = 8  # each its own polarity
THROAT_STATIONS = 48
THROAT_SECTORS = 4
LIMB_STATIONS = 20  # per limb, between 15 % and 85 % of its image
MIN_LIMB_PX = 12.0  # a limb shorter than this in an image is not sampled
MIN_LIMB_GAP_PX = 5.0  # the limbs closer than this in an image: not sampled there
LIMB_GAP_SHARE = 0.4  # of the gap to the other limb, the search's half-width at most
# Just outside the cone the near wall's outside is seen edge-on, a strip a pixel or two
# wide whose two sides both look like its limb: the limbs are sampled only from where they
# are at least 30° in azimuth from the nearest generator (cos 0.85).
LIMB_MAX_COS = 0.85
LINE_TOLERANCE_PX = 0.75
MIN_LINE_FRACTION = 0.6  # of a limb's stations on its line, or the limb is not used
MIN_THROAT_VISIBLE = 8  # fewer visible throat stations: none sampled
_RIM_PHI = np.linspace(0.0, 2.0 * np.pi, RIM_STATIONS, endpoint=False)
_THROAT_PHI = np.linspace(0.0, 2.0 * np.pi, THROAT_STATIONS, endpoint=False)
_LIMB_S = np.linspace(0.15, 0.85, LIMB_STATIONS)


class Edge(IntEnum):
    RIM = 0
    THROAT = 1
    LIMB_A = 2
    LIMB_B = 3


@dataclass(frozen=True)
class NozzleModel:
    throat_radius: float
    exit_radius: float  # inner
    length: float
    wall: float

    @property
    def tan_half_angle(self) -> float:
        return (self.exit_radius - self.throat_radius) / self.length

    @property
    def outer_apex_z(self) -> float:
        """z_F of the outer cone's apex (behind the throat)."""
        return -(self.throat_radius + self.wall) / self.tan_half_angle


@dataclass(frozen=True)
class NozzlePoints:
    """Sub-pixel edge points of both images and what they are of."""

    uv: FloatArray  # (N, 2)
    camera: np.ndarray  # (N,) int
    edge: np.ndarray  # (N,) Edge
    stations: np.ndarray  # (cameras, 4): stations in view and usable, per edge


@dataclass(frozen=True)
class NozzleFit:
    pose: RingPose  # origin: the throat's centre; axis: z_F
    covariance: FloatArray  # 5×5: origin (Σ_R1), tilt along basis[0], basis[1] (rad)
    basis: tuple[FloatArray, FloatArray]
    rms_px: float
    inliers: np.ndarray  # (cameras, 4) per edge
    stations: np.ndarray  # (cameras, 4)


def limb_ends(
    cam: Camera, model: NozzleModel, origins: FloatArray, axes: FloatArray,
    max_cos: float = 1.0,
) -> tuple[FloatArray, np.ndarray]:  # fmt: skip
    """The outer cone's two limbs of V poses in one camera: (V, 2, 2, 3) the 3-D points of
    each limb where it meets the throat's and the exit's planes, and (V,) whether the
    camera sees limbs at all (it lies outside the cone; with ``max_cos``, the limbs at least
    arccos(max_cos) in azimuth from the generator nearest the camera)."""
    tb = model.tan_half_angle
    apex = origins + model.outer_apex_z * axes
    w = cam.centre[None, :] - apex
    wz = np.sum(w * axes, axis=1)
    perp = w - wz[:, None] * axes
    rho = np.linalg.norm(perp, axis=1)
    c = tb * wz / np.maximum(rho, 1e-12)
    seen = (rho > 1e-9) & (np.abs(c) < max_cos)
    c = np.clip(c, -1.0, 1.0)
    e1 = perp / np.maximum(rho, 1e-12)[:, None]
    e2 = np.cross(axes, e1)
    s = np.sqrt(1.0 - c * c)
    out = np.empty((len(origins), 2, 2, 3))
    heights = (-model.outer_apex_z, model.length - model.outer_apex_z)  # above the apex
    for j, sign in enumerate((1.0, -1.0)):
        g = c[:, None] * e1 + sign * s[:, None] * e2  # the generator's radial direction
        d = tb * g + axes
        for i, h in enumerate(heights):
            out[:, j, i] = apex + h * d
    return out, seen


def _circle(
    centre: FloatArray, axis: FloatArray, radius: float, phi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    u, v = plane_basis(axis)
    radial = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
    return centre + radius * radial, radial


def _circle_stations(
    cam: Camera, centre: FloatArray, radial: FloatArray, radius: float, pts: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Pixels and unit normals (away from the circle's centre) of circle points."""
    X = np.concatenate([pts, pts + 1e-3 * radius * radial])
    p = _project(cam.C, X)
    n = len(pts)
    uv, out = p[:n], p[n:] - p[:n]
    return uv, out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def _throat_visible(cam: Camera, model: NozzleModel, pose: RingPose, pts: FloatArray) -> np.ndarray:
    """Whether each throat point is seen through the mouth."""
    to_cam = cam.centre[None, :] - pts
    along = to_cam @ pose.axis
    lam = model.length / np.maximum(along, 1e-12)
    X = pts + lam[:, None] * to_cam - (pose.origin + model.length * pose.axis)
    radial = X - (X @ pose.axis)[:, None] * pose.axis
    return (along > model.length) & (
        np.linalg.norm(radial, axis=1) < model.exit_radius - 0.5 * model.wall
    )


@dataclass(frozen=True)
class _Stations:
    uv: FloatArray
    normal: FloatArray
    half: FloatArray
    group: np.ndarray  # polarity groups
    camera: np.ndarray
    edge: np.ndarray


def stations(
    cams: tuple[Camera, ...], model: NozzleModel, pose: RingPose, size: tuple[int, int],
    window_px: float,
) -> _Stations:  # fmt: skip
    """Every edge's stations in each image at ``pose``, searched ``window_px`` either side."""
    rim_c = pose.origin + model.length * pose.axis
    rim, rim_radial = _circle(rim_c, pose.axis, model.exit_radius, _RIM_PHI)
    throat, throat_radial = _circle(pose.origin, pose.axis, model.throat_radius, _THROAT_PHI)
    ends, seen = limb_ends_all(cams, model, pose)
    parts: list[tuple[FloatArray, FloatArray, np.ndarray, int, int, FloatArray | float]] = []
    groups_per_cam = RIM_SECTORS + THROAT_SECTORS + 2
    for k, cam in enumerate(cams):
        g0 = k * groups_per_cam
        uv, nrm = _circle_stations(cam, rim_c, rim_radial, model.exit_radius, rim)
        sector = (np.arange(RIM_STATIONS) * RIM_SECTORS) // RIM_STATIONS
        parts.append((uv, nrm, g0 + sector, k, Edge.RIM, np.inf))
        vis = _throat_visible(cam, model, pose, throat)
        if vis.sum() >= MIN_THROAT_VISIBLE:
            uv, nrm = _circle_stations(cam, pose.origin, throat_radial, model.throat_radius, throat)
            sector = (np.arange(THROAT_STATIONS) * THROAT_SECTORS) // THROAT_STATIONS
            group = g0 + RIM_SECTORS + sector[vis]
            parts.append((uv[vis], nrm[vis], group, k, Edge.THROAT, np.inf))
        if not seen[k]:
            continue
        lines = [_project(cam.C, ends[k, j]) for j in range(2)]
        for j, (a, b) in enumerate(lines):
            d = b - a
            length = float(np.hypot(*d))
            if length < MIN_LIMB_PX:
                continue
            uv = a[None, :] + _LIMB_S[:, None] * d[None, :]
            nrm = np.repeat(np.array([[-d[1], d[0]]]) / length, LIMB_STATIONS, axis=0)
            # Where the two limbs run close (the axis seen near the half-angle off the line
            # of sight), the search stays off the other one; closer than MIN_LIMB_GAP_PX,
            # the limbs are not sampled there.
            oa, ob = lines[1 - j]
            gap = np.abs(_cross2(ob - oa, uv - oa)) / max(float(np.hypot(*(ob - oa))), 1e-9)
            half = np.where(gap >= MIN_LIMB_GAP_PX, LIMB_GAP_SHARE * gap, 0.0)
            group = np.full(LIMB_STATIONS, g0 + RIM_SECTORS + THROAT_SECTORS + j)
            parts.append((uv, nrm, group, k, Edge.LIMB_A + j, half))
    w, h = size
    margin = OFFSETS[-1] + 3.0
    uv = np.concatenate([p[0] for p in parts])
    inside = (uv[:, 0] > margin) & (uv[:, 0] < w - 1 - margin)
    inside &= (uv[:, 1] > margin) & (uv[:, 1] < h - 1 - margin)
    limit = np.concatenate([np.broadcast_to(p[5], len(p[0])) for p in parts])
    half = np.where(inside, np.minimum(limit, min(window_px, OFFSETS[-1] - 1.0)), 0.0)
    return _Stations(
        uv,
        np.concatenate([p[1] for p in parts]),
        half,
        np.concatenate([p[2] for p in parts]),
        np.concatenate([np.full(len(p[0]), p[3]) for p in parts]),
        np.concatenate([np.full(len(p[0]), int(p[4])) for p in parts]),
    )


def _cross2(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.asarray(a[0] * b[..., 1] - a[1] * b[..., 0])


def limb_ends_all(
    cams: tuple[Camera, ...], model: NozzleModel, pose: RingPose
) -> tuple[FloatArray, np.ndarray]:
    """(K, 2, 2, 3) limb end points and (K,) whether camera k sees limbs, at one pose."""
    out = [limb_ends(c, model, pose.origin[None], pose.axis[None], LIMB_MAX_COS) for c in cams]
    return np.stack([o[0][0] for o in out]), np.array([bool(o[1][0]) for o in out])


def sample_edges(
    images: tuple[np.ndarray, ...],
    cams: tuple[Camera, ...],
    model: NozzleModel,
    pose: RingPose,
    window_px: float,
) -> NozzlePoints:
    """The edge points in each image near the edges ``pose`` predicts."""
    h, w = images[0].shape[:2]
    st = stations(cams, model, pose, (w, h), window_px)
    use = st.half > 0
    if not use.any():
        z = np.zeros(0, int)
        return NozzlePoints(np.zeros((0, 2)), z, z, np.zeros((len(cams), len(Edge)), int))
    per_cam = [use & (st.camera == k) for k in range(len(cams))]
    canvas, shifts = _canvas(images, [st.uv[m] for m in per_cam], OFFSETS[-1] + 3.0)
    shift = np.stack([shifts[k] for k in st.camera])
    offset, ok = edge_offsets(
        canvas, (st.uv + shift)[use], st.normal[use], st.half[use], st.group[use]
    )
    src = np.flatnonzero(use)[ok]
    pts = st.uv[src] + offset[ok, None] * st.normal[src]
    counts = np.zeros((len(cams), len(Edge)), int)
    np.add.at(counts, (st.camera[use], st.edge[use]), 1)
    keep = np.ones(len(src), bool)
    for k in range(len(cams)):
        for e in (Edge.LIMB_A, Edge.LIMB_B):
            sel = (st.camera[src] == k) & (st.edge[src] == e)
            if counts[k, e] and not _straight(pts[sel], counts[k, e]):
                keep &= ~sel  # no straight edge there: the limb is not seen
                counts[k, e] = 0
    src, pts = src[keep], pts[keep]
    return NozzlePoints(pts, st.camera[src], st.edge[src], counts)


def _straight(uv: FloatArray, stations: int) -> bool:
    """Whether most of a limb's stations found points on one straight line (noise, the
    rim or a shadow across the search do not line up): within ``LINE_TOLERANCE_PX`` of the
    line fitted to them, refitted once to those within twice that."""
    if len(uv) < max(6, MIN_LINE_FRACTION * stations):
        return False
    sel = np.ones(len(uv), bool)
    for tol in (2.0 * LINE_TOLERANCE_PX, LINE_TOLERANCE_PX):
        c = uv[sel].mean(axis=0)
        _, _, vt = np.linalg.svd(uv[sel] - c, full_matrices=False)
        sel = np.abs((uv - c) @ vt[1]) <= tol
        if sel.sum() < 3:
            return False
    return bool(sel.sum() >= MIN_LINE_FRACTION * stations)


def _variants(
    pose: RingPose, basis: tuple[FloatArray, FloatArray], steps: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Origins and axes of the pose and of its five parameters each moved by its step."""
    origins = np.repeat(pose.origin[None], 6, axis=0)
    axes = np.repeat(pose.axis[None], 6, axis=0)
    origins[1:4] += np.diag(steps[:3])
    axes[4] += steps[3] * basis[0]
    axes[5] += steps[4] * basis[1]
    return origins, axes / np.linalg.norm(axes, axis=1, keepdims=True)


def residuals(
    cams: tuple[Camera, ...], model: NozzleModel, pts: NozzlePoints, origins: FloatArray,
    axes: FloatArray,
) -> FloatArray:  # fmt: skip
    """(V, N) distances (px) of the points from their edges at V poses: Sampson distances
    from the rim's and the throat's images, distances from the limbs' lines (NaN where a
    pose has no limbs)."""
    out = np.full((len(origins), len(pts.uv)), np.nan)
    for edge, centres, radius in (
        (Edge.RIM, origins + model.length * axes, model.exit_radius),
        (Edge.THROAT, origins, model.throat_radius),
    ):
        sel = pts.edge == edge
        if sel.any():
            Q = circle_conics(cams, centres, axes, np.array([radius]))[:, :, 0]
            out[:, sel] = _sampson(Q[:, pts.camera[sel]], pts.uv[sel])
    for k, cam in enumerate(cams):
        limb = (pts.camera == k) & (pts.edge >= Edge.LIMB_A)
        if not limb.any():
            continue
        ends, seen = limb_ends(cam, model, origins, axes)
        for j in range(2):
            sel = limb & (pts.edge == Edge.LIMB_A + j)
            if not sel.any():
                continue
            a, b = _project(cam.C, ends[:, j, 0]), _project(cam.C, ends[:, j, 1])
            d = b - a
            n = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
            rel = pts.uv[sel][None, :, :] - a[:, None, :]
            dist = np.sum(rel * n[:, None, :], axis=2)
            out[:, sel] = np.where(seen[:, None], dist, np.nan)
    return out


def fit_nozzle(
    cams: tuple[Camera, ...],
    model: NozzleModel,
    pts: NozzlePoints,
    pose: RingPose,
    iterations: int = 3,
    refresh_jacobian: bool = True,
) -> NozzleFit | None:
    """Gauss–Newton on the throat's centre and the axis's tilt; None without enough points
    or where the points leave the model's edges (a limb that the pose no longer has).
    Without ``refresh_jacobian`` the first step's Jacobian serves the next ones and the
    covariance (a close start: tracking)."""
    n_pts = len(pts.uv)
    if n_pts < 12:
        return None
    steps = np.full(5, 1e-6)
    keep = np.ones(n_pts, bool)
    basis = plane_basis(pose.axis)
    J: FloatArray | None = None
    for it in range(iterations + 1):
        fresh = J is None or refresh_jacobian
        if fresh:
            d = residuals(cams, model, pts, *_variants(pose, basis, steps))
            r, J = d[0], ((d[1:] - d[0]) / steps[:, None]).T
        else:
            r = residuals(cams, model, pts, pose.origin[None], pose.axis[None])[0]
        assert J is not None
        finite = np.isfinite(r) & np.all(np.isfinite(J), axis=1)
        if it > 0:  # beyond 3 robust σ (the median |r| of the last inliers) are outliers
            a = np.abs(np.where(finite, r, np.inf))
            kept = a[keep & finite]
            if len(kept) < 12:
                return None
            mad = float(np.partition(kept, len(kept) // 2)[len(kept) // 2])
            keep = a <= max(3.0 * 1.4826 * mad, 0.25)
        keep &= finite
        if keep.sum() < 12:
            return None
        Jk = J[keep]
        try:
            N_inv = np.linalg.inv(Jk.T @ Jk)
        except np.linalg.LinAlgError:
            return None
        if it == iterations:
            break
        delta = -N_inv @ (Jk.T @ r[keep])
        axis = pose.axis + delta[3] * basis[0] + delta[4] * basis[1]
        pose = RingPose(pose.origin + delta[:3], axis / np.linalg.norm(axis))
        if refresh_jacobian:
            basis = plane_basis(pose.axis)
    dof = max(int(keep.sum()) - 5, 1)
    sigma2 = float(np.sum(r[keep] ** 2) / dof)
    inl = np.zeros((len(cams), len(Edge)), int)
    np.add.at(inl, (pts.camera[keep], pts.edge[keep]), 1)
    return NozzleFit(
        pose, np.asarray(sigma2 * N_inv, float), basis, float(np.sqrt(sigma2)), inl, pts.stations
    )
