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
MIN_CONTRAST = 6.0  # grey levels per px of the averaged, smoothed profile
_PHI = np.linspace(0.0, 2.0 * np.pi, STATIONS, endpoint=False)
_COS, _SIN = np.cos(_PHI), np.sin(_PHI)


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
    cam: Camera, model: RingModel, pose: RingPose, basis: tuple[FloatArray, FloatArray],
    size: tuple[int, int],
) -> tuple[FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """The stations of the front face's two edges in one image, STATIONS each (outer
    first): pixels (2m, 2), unit normals pointing away from the face (2m, 2), and each
    one's search half-width in px (0: unusable)."""
    u, v = basis
    edges = model.edges()
    radii = np.repeat([r for r, _ in edges], STATIONS)
    wall = np.repeat([w for _, w in edges], STATIONS)
    cos, sin = np.tile(_COS, len(edges)), np.tile(_SIN, len(edges))
    radial = cos[:, None] * u + sin[:, None] * v
    front = pose.front_centre(model) + radii[:, None] * radial
    uv = _project(cam.C, front)
    t = _project(cam.C, front + (1e-3 * radii)[:, None] * (cos[:, None] * v - sin[:, None] * u))
    t -= uv
    normal = np.column_stack([t[:, 1], -t[:, 0]])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    off_face = _project(cam.C, front + 1e-3 * wall[:, None] * radial) - uv
    normal *= np.sign(np.sum(normal * off_face, axis=1))[:, None]
    # The wall beside each edge: its far edge is where it meets the bus, lip_height back.
    facing = np.sum(wall[:, None] * radial * (cam.centre - front), axis=1) > 0.0
    base = _project(cam.C, front - model.lip_height * pose.axis[None, :])
    wall_px = np.abs(np.sum((base - uv) * normal, axis=1))
    half = np.full(len(uv), OFFSETS[-1] - 1.0)
    half = np.where(facing, np.where(wall_px >= MIN_WALL_PX, 0.5 * wall_px, 0.0), half)
    w, h = size
    margin = OFFSETS[-1] + 3.0
    inside = (uv[:, 0] > margin) & (uv[:, 0] < w - 1 - margin)
    inside &= (uv[:, 1] > margin) & (uv[:, 1] < h - 1 - margin)
    return uv, normal, np.where(inside, np.minimum(half, OFFSETS[-1] - 1.0), 0.0)


def stack_images(images: tuple[np.ndarray, ...]) -> np.ndarray:
    """The images one above the other, as float32: one image to sample them all."""
    return np.concatenate(images, axis=0).astype(np.float32)


def sample_edges(
    stacked: np.ndarray,
    cams: tuple[Camera, ...],
    model: RingModel,
    pose: RingPose,
    half_window_px: float,
) -> list[EdgePoints]:
    """The front face's edge points in each image (``stack_images``) near the edges
    ``pose`` predicts, searched within ``half_window_px`` of them."""
    h = stacked.shape[0] // len(cams)
    w = stacked.shape[1]
    basis = plane_basis(pose.axis)
    uvs, nrms, halves = [], [], []
    for k, cam in enumerate(cams):
        uv, nrm, half = _stations(cam, model, pose, basis, (w, h))
        uvs.append(uv + np.array([0.0, k * h]))  # 7 px or more inside their own image
        nrms.append(nrm)
        halves.append(np.minimum(half, half_window_px))
    uv, nrm, half = np.concatenate(uvs), np.concatenate(nrms), np.concatenate(halves)
    group = np.repeat(np.arange(len(cams) * len(model.edges())), STATIONS)
    use = half > 0
    pts, pt_group = edge_points(stacked, uv[use], nrm[use], half[use], group[use])
    out = []
    for g in range(len(cams) * len(model.edges())):
        k, e = divmod(g, len(model.edges()))
        sel = pts[pt_group == g] - np.array([0.0, k * h])
        out.append(EdgePoints(k, model.edges()[e][0], sel, int(np.sum(use & (group == g)))))
    return out


def edge_points(
    image: np.ndarray, uv: FloatArray, nrm: FloatArray, half: FloatArray, group: np.ndarray
) -> tuple[FloatArray, np.ndarray]:
    """The gradient peak along each station's normal within its half-width (px), of the
    polarity most of its ``group``'s stations have; the points and their groups."""
    if len(uv) == 0:
        return np.zeros((0, 2)), np.zeros(0, int)
    tang = np.column_stack([-nrm[:, 1], nrm[:, 0]])
    pos = (
        uv[:, None, None, :]
        + OFFSETS[None, :, None, None] * nrm[:, None, None, :]
        + TANGENT[None, None, :, None] * tang[:, None, None, :]
    )  # (m, offsets, tangent, 2)
    m = len(uv)
    mx = pos[..., 0].reshape(m, -1).astype(np.float32)
    my = pos[..., 1].reshape(m, -1).astype(np.float32)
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
    offset = s[k] + np.where(ok, frac, 0.0) * step
    return np.asarray((uv + offset[:, None] * nrm)[ok]), group[ok]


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
    basis: tuple[FloatArray, FloatArray], steps: FloatArray,
) -> tuple[FloatArray, FloatArray]:  # fmt: skip
    origins, axes = _variants(pose, basis, steps)
    radii = np.array([r for r, _ in model.edges()])
    Q = circle_conics(cams, origins + model.lip_height * axes, axes, radii)
    d = _sampson(Q[:, pts.camera, pts.radius], pts.uv)  # (6, N)
    return d[0], ((d[1:] - d[0]) / steps[:, None]).T


def fit_ring(
    cams: tuple[Camera, ...],
    model: RingModel,
    edges: list[EdgePoints],
    pose: RingPose,
    iterations: int = 3,
) -> RingFit | None:
    """Gauss–Newton on the origin and the axis's tilt; None without enough points."""
    n_pts = sum(len(e.uv) for e in edges)
    if n_pts < 12:
        return None
    pts = _points(edges, model)
    steps = np.full(5, 1e-6)
    keep = np.ones(n_pts, bool)
    basis = plane_basis(pose.axis)
    for it in range(iterations + 1):
        r, J = _residuals_and_jacobian(cams, model, pts, pose, basis, steps)
        if it > 0:
            med = float(np.median(r[keep]))
            mad = float(np.median(np.abs(r[keep] - med)))
            keep = np.abs(r - med) <= max(3.0 * 1.4826 * mad, 0.25)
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
