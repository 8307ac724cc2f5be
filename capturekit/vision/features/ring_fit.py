"""The PAF ring's model fit: sub-pixel edge points across its predicted edges in both images,
and the stereo fit of the ring's five observable degrees of freedom to them.

The ring's front face (an annulus at z_F = ``lip_height``) images as two ellipses, its
outer and inner edges; their points are sampled across the ellipses that the current pose
predicts (gradient peak on a profile along the edge's normal, averaged over three
neighbouring profiles, parabolic interpolation). Where a wall of the lip faces the camera,
its far edge (the circle where it meets the bus) lies beside the front edge: a station is
used only where the two are at least ``MIN_WALL_PX`` apart, and its search stays on the
front edge's side. The fit moves Σ_F's origin (3) and tilts its axis (2) to minimize the
Sampson distances of the points from the projected circles in both images (Gauss–Newton,
points beyond 3 robust σ dropped); the roll about the axis does not change a circle's image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from capturekit.core.camera.conics import plane_basis
from capturekit.core.spatial.frames import FloatArray

STATIONS = 96  # per edge and image
OFFSETS = np.arange(-4.0, 4.0001, 0.5)  # px along the edge's normal
TANGENT = np.array([-1.0, 0.0, 1.0])  # px along the edge: three profiles averaged
MIN_WALL_PX = 2.0
_OFFSETS32, _TANGENT32 = OFFSETS.astype(np.float32), TANGENT.astype(np.float32)
MIN_CONTRAST = 6.0  # grey levels per px of the averaged, smoothed profile
_PHI = np.linspace(0.0, 2.0 * np.pi, STATIONS, endpoint=False)
# The stations of both front edges, outer then inner (RingModel.edges' order).
_RING_COS, _RING_SIN = np.tile(np.cos(_PHI), 2), np.tile(np.sin(_PHI), 2)
_OUTER = np.repeat([True, False], STATIONS)
_WALL = np.where(_OUTER, 1.0, -1.0)  # the side of the face the edge's wall is on (radially)


@dataclass(frozen=True)
class RingModel:
    outer_radius: float
    inner_radius: float
    lip_height: float

    def edges(self) -> tuple[tuple[float, float], ...]:
        """(radius, sign of the wall's outward normal) of the front face's two edges."""
        return ((self.outer_radius, 1.0), (self.inner_radius, -1.0))


@dataclass(frozen=True)
class Camera:
    C: FloatArray  # 3×4, Σ_R1 to pixels
    M_inv: FloatArray  # the inverse of C's left 3×3
    centre: FloatArray  # optical centre in Σ_R1

    @classmethod
    def from_projection(cls, C: FloatArray) -> Camera:
        P = np.asarray(C, float)
        M_inv = np.linalg.inv(P[:, :3])
        return cls(P, M_inv, -M_inv @ P[:, 3])


@dataclass(frozen=True)
class RingPose:
    origin: FloatArray  # Σ_F's origin (the lip's base, z_F = 0) in Σ_R1
    axis: FloatArray  # z_F in Σ_R1, out of the bus (towards the cameras)

    def front_centre(self, model: RingModel) -> FloatArray:
        return np.asarray(self.origin + model.lip_height * self.axis)


@dataclass(frozen=True)
class EdgePoints:
    """The sub-pixel points of one edge (``radius``) in one image (``camera``)."""

    camera: int
    radius: float
    uv: FloatArray  # (n, 2)
    stations: int  # stations that were in view and usable


@dataclass(frozen=True)
class RingFit:
    pose: RingPose
    covariance: FloatArray  # 5×5: origin (Σ_R1), tilt along basis[0], basis[1] (rad)
    basis: tuple[FloatArray, FloatArray]
    rms_px: float
    inliers: tuple[int, ...]  # per camera
    stations: tuple[int, ...]  # per camera


def _project(C: FloatArray, X: FloatArray) -> FloatArray:
    p = X @ C[:, :3].T + C[:, 3]
    return np.asarray(p[:, :2] / p[:, 2:3])


def _stations(
    cams: tuple[Camera, ...], model: RingModel, pose: RingPose, size: tuple[int, int]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The stations of the front face's two edges in each image, STATIONS per edge (outer
    first, camera after camera): pixels (K·2m, 2), unit normals pointing away from the face
    (K·2m, 2), and each one's search half-width in px (0: unusable)."""
    u, v = plane_basis(pose.axis)
    radial = _RING_COS[:, None] * u + _RING_SIN[:, None] * v
    tangent = _RING_COS[:, None] * v - _RING_SIN[:, None] * u
    wall = _WALL
    radii = np.where(_OUTER, model.outer_radius, model.inner_radius)
    front = pose.front_centre(model) + radii[:, None] * radial
    # Each station, a step along the edge, a step off the face, and the wall's far edge.
    X = np.concatenate(
        [front, front + (1e-3 * radii)[:, None] * tangent, front + 1e-3 * wall[:, None] * radial,
         front - model.lip_height * pose.axis[None, :]]
    )  # fmt: skip
    n = len(front)
    uvs, normals, halves = [], [], []
    w, h = size
    margin = OFFSETS[-1] + 3.0
    for cam in cams:
        p = _project(cam.C, X)
        uv, t, off_face, base = p[:n], p[n : 2 * n] - p[:n], p[2 * n : 3 * n] - p[:n], p[3 * n :]
        normal = np.column_stack([t[:, 1], -t[:, 0]])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        normal *= np.sign(np.sum(normal * off_face, axis=1))[:, None]
        # The wall beside each edge, where it faces the camera: keep off its far edge.
        facing = np.sum(wall[:, None] * radial * (cam.centre - front), axis=1) > 0.0
        wall_px = np.abs(np.sum((base - uv) * normal, axis=1))
        half = np.where(
            facing, np.where(wall_px >= MIN_WALL_PX, 0.5 * wall_px, 0.0), OFFSETS[-1] - 1.0
        )
        inside = (uv[:, 0] > margin) & (uv[:, 0] < w - 1 - margin)
        inside &= (uv[:, 1] > margin) & (uv[:, 1] < h - 1 - margin)
        uvs.append(uv)
        normals.append(normal)
        halves.append(np.where(inside, np.minimum(half, OFFSETS[-1] - 1.0), 0.0))
    return np.concatenate(uvs), np.concatenate(normals), np.concatenate(halves)


def _canvas(
    images: tuple[np.ndarray, ...], uvs: list[FloatArray], margin: float
) -> tuple[np.ndarray, list[FloatArray]]:
    """The parts of the images around their stations, as float32, one above the other in
    one canvas (one remap samples them all; converting the crops only saves most of the
    conversion), and each image's pixel offset into it (added to its pixels)."""
    boxes = []
    for image, uv in zip(images, uvs, strict=True):
        h, w = image.shape[:2]
        if len(uv) == 0:
            boxes.append((0, 0, 0, 0))
            continue
        lo = np.floor(uv.min(axis=0) - margin).astype(int)
        hi = np.ceil(uv.max(axis=0) + margin).astype(int)
        x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        boxes.append((x0, y0, min(int(hi[0]), w - 1) + 1, min(int(hi[1]), h - 1) + 1))
    width = max(1, max(x1 - x0 for x0, _y0, x1, _y1 in boxes))
    height = max(1, sum(y1 - y0 for _x0, y0, _x1, y1 in boxes))
    canvas = np.zeros((height, width), np.float32)
    shifts, row = [], 0
    for image, (x0, y0, x1, y1) in zip(images, boxes, strict=True):
        canvas[row : row + y1 - y0, : x1 - x0] = image[y0:y1, x0:x1]
        shifts.append(np.array([-x0, row - y0], float))
        row += y1 - y0
    return canvas, shifts


def sample_edges(
    images: tuple[np.ndarray, ...],
    cams: tuple[Camera, ...],
    model: RingModel,
    pose: RingPose,
    half_window_px: float,
) -> list[EdgePoints]:
    """The front face's edge points in each image near the edges ``pose`` predicts,
    searched within ``half_window_px`` of them."""
    h, w = images[0].shape[:2]
    n_edges = len(model.edges())
    group = np.repeat(np.arange(len(cams) * n_edges), STATIONS)
    uv_all, nrm_all, half = _stations(cams, model, pose, (w, h))
    half = np.minimum(half, half_window_px)
    n_k = STATIONS * n_edges
    uvs = [uv_all[k * n_k : (k + 1) * n_k] for k in range(len(cams))]
    use = half > 0
    canvas, shifts = _canvas(
        images, [uv[use[k * n_k : (k + 1) * n_k]] for k, uv in enumerate(uvs)], OFFSETS[-1] + 3.0
    )
    uv = np.concatenate([uv + shift for uv, shift in zip(uvs, shifts, strict=True)])
    pts, pt_group = edge_points(canvas, uv[use], nrm_all[use], half[use], group[use])
    out = []
    for g in range(len(cams) * n_edges):
        k, e = divmod(g, n_edges)
        sel = pts[pt_group == g] - shifts[k]
        out.append(EdgePoints(k, model.edges()[e][0], sel, int(np.sum(use & (group == g)))))
    return out


def edge_points(
    image: np.ndarray, uv: FloatArray, nrm: FloatArray, half: FloatArray, group: np.ndarray
) -> tuple[FloatArray, np.ndarray]:
    """The gradient peak along each station's normal within its half-width (px), of the
    polarity most of its ``group``'s stations have; the points and their groups."""
    if len(uv) == 0:
        return np.zeros((0, 2)), np.zeros(0, int)
    offset, ok = edge_offsets(image, uv, nrm, half, group)
    return np.asarray((uv + offset[:, None] * nrm)[ok]), group[ok]


def edge_offsets(
    image: np.ndarray, uv: FloatArray, nrm: FloatArray, half: FloatArray, group: np.ndarray
) -> tuple[FloatArray, np.ndarray]:
    """``edge_points``' search: each station's offset (px) along its normal, and whether it
    found an edge there (stations at least one)."""
    m = len(uv)
    # The samples station + offset · normal + t · tangent (tangent = normal turned +90°),
    # (m, offsets, tangent) per coordinate, built as float32 maps for remap.
    off, tan = _OFFSETS32[None, :, None], _TANGENT32[None, None, :]
    u, v = uv.astype(np.float32).T
    nx, ny = nrm.astype(np.float32).T
    mx = (u[:, None, None] + off * nx[:, None, None] - tan * ny[:, None, None]).reshape(m, -1)
    my = (v[:, None, None] + off * ny[:, None, None] + tan * nx[:, None, None]).reshape(m, -1)
    src = image if image.dtype == np.float32 else image.astype(np.float32)
    prof = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = prof.reshape(m, OFFSETS.size, TANGENT.size).mean(axis=2)
    prof[:, 1:-1] = 0.25 * prof[:, :-2] + 0.5 * prof[:, 1:-1] + 0.25 * prof[:, 2:]
    step = OFFSETS[1] - OFFSETS[0]
    grad = (prof[:, 2:] - prof[:, :-2]) / (2.0 * step)  # at OFFSETS[1:-1]
    s = OFFSETS[1:-1]
    rows = np.arange(m)
    strongest = grad[rows, np.argmax(np.abs(grad), axis=1)]
    # The polarity of each group: the sign of the sum of its stations' strongest signs.
    votes = np.bincount(group, weights=np.sign(strongest), minlength=int(group.max()) + 1)
    polarity = np.where(votes[group] >= 0, 1.0, -1.0)
    g = np.where(np.abs(s)[None, :] <= half[:, None], polarity[:, None] * grad, -np.inf)
    k = np.argmax(g, axis=1)
    ok = (k > 0) & (k < len(s) - 1) & (g[rows, k] >= MIN_CONTRAST)
    k = np.clip(k, 1, len(s) - 2)
    g0, g1, g2 = g[rows, k - 1], g[rows, k], g[rows, k + 1]
    ok &= np.isfinite(g0) & np.isfinite(g2)
    denom = np.where(ok, g0 - 2.0 * g1 + g2, -1.0)
    frac = np.clip(0.5 * (g0 - g2) / np.where(np.abs(denom) > 1e-9, denom, -1.0), -0.5, 0.5)
    return np.asarray(s[k] + np.where(ok, frac, 0.0) * step), ok


def circle_conics(
    cams: tuple[Camera, ...], centres: FloatArray, normals: FloatArray, radii: FloatArray
) -> FloatArray:
    """Image conics (V, K, R, 3, 3) of circles of V poses (centres, unit normals (V, 3)) and
    R radii in K cameras, unnormalized, without a basis of their planes.

    A pixel's ray O + λd (d = M⁻¹x̃ for C = [M | p]) meets the plane n·(X − c) = 0 on the
    circle |X − c| = r iff |(n·d) w + s d|² = r² (n·d)², w = O − c, s = −n·w: the conic
    M⁻ᵀ [(|w|² − r²) nnᵀ + s (nwᵀ + wnᵀ) + s² I] M⁻¹.
    """
    n = normals
    nn = n[:, :, None] * n[:, None, :]
    out = []
    for cam in cams:
        w = cam.centre[None, :] - centres
        s = -np.sum(n * w, axis=1)
        nw = n[:, :, None] * w[:, None, :]
        base = s[:, None, None] * (nw + np.swapaxes(nw, 1, 2)) + (s * s)[:, None, None] * np.eye(3)
        ww = np.sum(w * w, axis=1)
        A = base[:, None] + (ww[:, None] - radii[None, :] ** 2)[..., None, None] * nn[:, None]
        out.append(cam.M_inv.T @ A @ cam.M_inv)
    return np.stack(out, axis=1)


def _sampson(Q: FloatArray, uv: FloatArray) -> FloatArray:
    """Sampson distances (V, N) of points (N, 2) from their conics Q (V, N, 3, 3)."""
    x, y = uv[:, 0], uv[:, 1]
    a, b, c = Q[..., 0, 0], Q[..., 0, 1], Q[..., 1, 1]
    d, e, f = Q[..., 0, 2], Q[..., 1, 2], Q[..., 2, 2]
    alg = a * x * x + 2 * b * x * y + c * y * y + 2 * d * x + 2 * e * y + f
    gx, gy = a * x + b * y + d, b * x + c * y + e
    return np.asarray(alg / np.maximum(2.0 * np.hypot(gx, gy), 1e-300))


@dataclass(frozen=True)
class _Points:
    uv: FloatArray  # (N, 2)
    camera: np.ndarray  # (N,) int
    radius: np.ndarray  # (N,) int: index into RingModel.edges()


def _points(edges: list[EdgePoints], model: RingModel) -> _Points:
    radii = [r for r, _ in model.edges()]
    return _Points(
        np.concatenate([e.uv for e in edges]),
        np.concatenate([np.full(len(e.uv), e.camera) for e in edges]),
        np.concatenate([np.full(len(e.uv), radii.index(e.radius)) for e in edges]),
    )


def _variants(
    pose: RingPose, basis: tuple[FloatArray, FloatArray], steps: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Origins and axes of the pose and of its five parameters each moved by its step."""
    origins = np.repeat(pose.origin[None], 6, axis=0)
    axes = np.repeat(pose.axis[None], 6, axis=0)
    origins[1:4] += np.diag(steps[:3])
    axes[4] += steps[3] * basis[0]
    axes[5] += steps[4] * basis[1]
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return origins, axes


def _residuals_and_jacobian(
    cams: tuple[Camera, ...], model: RingModel, pts: _Points, pose: RingPose,
    basis: tuple[FloatArray, FloatArray], steps: FloatArray, jacobian: bool = True,
) -> tuple[FloatArray, FloatArray | None]:  # fmt: skip
    """The points' Sampson distances at ``pose`` and, with ``jacobian``, their forward
    differences along the five parameters."""
    origins, axes = _variants(pose, basis, steps)
    if not jacobian:
        origins, axes = origins[:1], axes[:1]
    radii = np.array([r for r, _ in model.edges()])
    Q = circle_conics(cams, origins + model.lip_height * axes, axes, radii)
    d = _sampson(Q[:, pts.camera, pts.radius], pts.uv)  # (6, N)
    return d[0], ((d[1:] - d[0]) / steps[:, None]).T if jacobian else None


def fit_ring(
    cams: tuple[Camera, ...],
    model: RingModel,
    edges: list[EdgePoints],
    pose: RingPose,
    iterations: int = 3,
    refresh_jacobian: bool = True,
) -> RingFit | None:
    """Gauss–Newton on the origin and the axis's tilt; None without enough points. Without
    ``refresh_jacobian`` the first step's Jacobian serves the next ones and the covariance
    (a close start: tracking), which saves most of their cost."""
    n_pts = sum(len(e.uv) for e in edges)
    if n_pts < 12:
        return None
    pts = _points(edges, model)
    steps = np.full(5, 1e-6)
    keep = np.ones(n_pts, bool)
    basis = plane_basis(pose.axis)
    J: FloatArray | None = None
    for it in range(iterations + 1):
        fresh = J is None or refresh_jacobian
        r, J_new = _residuals_and_jacobian(cams, model, pts, pose, basis, steps, fresh)
        J = J_new if J_new is not None else J
        assert J is not None
        if it > 0:  # beyond 3 robust σ (the median |r| of the last inliers) are outliers
            a = np.abs(r)
            kept = a[keep]
            mad = float(np.partition(kept, len(kept) // 2)[len(kept) // 2])
            keep = a <= max(3.0 * 1.4826 * mad, 0.25)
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
    inl = [int(np.sum(keep & (pts.camera == k))) for k in range(len(cams))]
    sta = [sum(e.stations for e in edges if e.camera == k) for k in range(len(cams))]
    return RingFit(
        pose,
        np.asarray(sigma2 * N_inv, float),
        basis,
        float(np.sqrt(sigma2)),
        tuple(inl),
        tuple(sta),
    )
