"""The bus box's model fit for ``body_contour``: its visible edges in both images, sub-pixel
edge points across them, and the stereo fit of the box's six degrees of freedom.

The box (``target.body_size``, centred on the body frame Σ_B) has 8 vertices, 6 faces and
12 edges. At a pose ``T_r1_from_body`` an edge is seen by a camera where one of its two faces
faces that camera; it is *used* where it has contrast: a silhouette edge of a lit face, or a
crease between two faces lit differently (the Lambertian shading ``max(0, n·s)`` of each face
from the Sun's direction in Σ_R1, which the chaser knows; without it every seen edge). Each
used edge has stations along its middle 84 %; at each, the gradient profile across the
projected edge (three neighbouring profiles averaged, 0.5 px steps) gives the edge's
sub-pixel position: its peak of the expected sign (bright face against dark, or the brighter
face against the darker), parabolic. The fit moves Σ_B (3 positions, 3 rotations, the rotation
on the right: R Exp(δθ)) to minimise the points' distances from the projected edges along
their normals in both images (Gauss–Newton, Huber weights, points beyond 3 robust σ dropped).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from capturekit.core.spatial.frames import FloatArray
from capturekit.vision.features.ring_fit import Camera

STEP_PX = 0.5  # along a profile
TANGENT_PX = (-1.0, 0.0, 1.0)  # three profiles averaged
MIN_CONTRAST = 5.0  # grey levels per px of the averaged profile's derivative
MIN_SHADE = 0.12  # a face's shading difference worth an edge (max(0, n·s) units)
STRONG_SHADE = 0.25  # ... and one whose points must be found (the verification's share)
STATION_SPACING_PX = 5.0
MIN_STATIONS, MAX_STATIONS = 4, 24  # per edge and image
EDGE_SPAN = (0.08, 0.92)  # the stations' share of an edge (the corners left out)
HUBER_K = 1.5


def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _exp(w: FloatArray) -> FloatArray:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_rotvec(w).as_matrix())


@dataclass(frozen=True)
class BoxModel:
    """The bus box: half its size along Σ_B's axes."""

    half: FloatArray

    @classmethod
    def of_size(cls, size_xyz: tuple[float, ...] | FloatArray) -> BoxModel:
        return cls(0.5 * np.asarray(size_xyz, float))

    @cached_property
    def vertices(self) -> FloatArray:
        """(8, 3), index 4·ix + 2·iy + iz (0: the − side), as ``contour_vertices``."""
        signs = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))
        return signs * self.half

    @cached_property
    def faces(self) -> list[tuple[int, float]]:
        """(axis, sign) of the six faces; face j is ``faces[j]``."""
        return [(k, s) for k in range(3) for s in (-1.0, 1.0)]

    @cached_property
    def face_axes(self) -> np.ndarray:
        return np.array([k for k, _ in self.faces])

    @cached_property
    def face_signs(self) -> FloatArray:
        return np.array([sgn for _, sgn in self.faces])

    @cached_property
    def edges(self) -> list[tuple[int, int, int, int]]:
        """(vertex a, vertex b, face, face) of the 12 edges."""
        out = []
        for a in range(3):
            b, c = (a + 1) % 3, (a + 2) % 3
            for sb, sc in itertools.product((0, 1), repeat=2):
                idx = [0, 0, 0]
                idx[b], idx[c] = sb, sc
                v0 = 4 * idx[0] + 2 * idx[1] + idx[2]
                idx[a] = 1
                v1 = 4 * idx[0] + 2 * idx[1] + idx[2]
                out.append((v0, v1, 2 * b + sb, 2 * c + sc))
        return out

    def symmetries(self) -> list[FloatArray]:
        """The rotations S that map the box onto itself (R and R·S are the same box): the
        signed permutations of determinant 1 among axes of equal size."""
        out = []
        for perm in itertools.permutations(range(3)):
            if not np.allclose(self.half[list(perm)], self.half, rtol=1e-6):
                continue
            for signs in itertools.product((-1.0, 1.0), repeat=3):
                S = np.zeros((3, 3))
                for i, j in enumerate(perm):
                    S[i, j] = signs[i]
                if np.linalg.det(S) > 0:
                    out.append(S)
        return out


@dataclass(frozen=True)
class BoxPose:
    R: FloatArray  # Σ_B's axes in Σ_R1
    t: FloatArray  # Σ_B's origin (the box's centre) in Σ_R1

    def moved(self, dx: FloatArray) -> BoxPose:
        return BoxPose(self.R @ _exp(dx[3:]), self.t + dx[:3])


@dataclass(frozen=True)
class EdgeStations:
    """The stations of the used edges in one image: 3D points on the box (Σ_B), their
    projections, the edges' image normals, the expected sign of the profile's derivative
    along the normal (0: either) and the edge each belongs to."""

    camera: int
    points_body: FloatArray  # (n, 3)
    uv: FloatArray  # (n, 2)
    normal: FloatArray  # (n, 2)
    sign: FloatArray  # (n,)
    edge: np.ndarray  # (n,) int
    strong: np.ndarray  # (n,) bool: of an edge of clear contrast (counted by the checks)


def face_shading(model: BoxModel, pose: BoxPose, sun_r1: FloatArray | None) -> FloatArray:
    """(6,) max(0, n·s) of each face (ones without a Sun)."""
    if sun_r1 is None:
        return np.ones(6)
    s = np.asarray(sun_r1, float) / np.linalg.norm(sun_r1)
    n = np.array([sgn * pose.R[:, k] for k, sgn in model.faces])
    return np.clip(n @ s, 0.0, None)


def front_faces(model: BoxModel, pose: BoxPose, cam: Camera) -> np.ndarray:
    """(6,) bool: the faces that face the camera."""
    n = pose.R[:, model.face_axes].T * model.face_signs[:, None]  # (6, 3) outward normals
    centres = pose.t + n * model.half[model.face_axes][:, None]
    return np.asarray(np.sum(n * (cam.centre - centres), axis=1) > 0.0)


def project(C: FloatArray, X: FloatArray) -> FloatArray:
    x = X @ C[:, :3].T + C[:, 3]
    return x[:, :2] / x[:, 2:3]


def stations(
    model: BoxModel, pose: BoxPose, cam: Camera, k: int, sun_r1: FloatArray | None
) -> EdgeStations:
    """The stations of the edges camera ``cam`` sees with contrast at ``pose``."""
    front = front_faces(model, pose, cam)
    shade = face_shading(model, pose, sun_r1)
    V = model.vertices
    Vr = V @ pose.R.T + pose.t
    uvV = project(cam.C, Vr)
    n_faces = pose.R[:, model.face_axes].T * model.face_signs[:, None]
    face_uv = project(cam.C, pose.t + n_faces * model.half[model.face_axes][:, None])
    pts, uvs, nrm, sgns, eid, strong = [], [], [], [], [], []
    for e, (a, b, fa, fb) in enumerate(model.edges):
        if not (front[fa] or front[fb]):
            continue
        d = uvV[b] - uvV[a]
        length = float(np.hypot(*d))
        if not np.isfinite(length) or length < 4.0:
            continue
        n = np.array([-d[1], d[0]]) / length
        mid = 0.5 * (uvV[a] + uvV[b])
        # Brightness on the +n and −n sides: the front face whose centre lies there.
        side = {1.0: 0.0, -1.0: 0.0}
        for f in (fa, fb):
            if front[f]:
                side[1.0 if float(n @ (face_uv[f] - mid)) > 0 else -1.0] = shade[f]
        diff = side[1.0] - side[-1.0]
        if sun_r1 is not None and abs(diff) < MIN_SHADE:
            continue
        sign = float(np.sign(diff)) if sun_r1 is not None else 0.0
        m = int(np.clip(length / STATION_SPACING_PX, MIN_STATIONS, MAX_STATIONS))
        s = np.linspace(*EDGE_SPAN, m)[:, None]
        P = V[a] + s * (V[b] - V[a])
        pts.append(P)
        uvs.append(uvV[a] + s * d)
        nrm.append(np.repeat(n[None], m, 0))
        sgns.append(np.full(m, sign))
        eid.append(np.full(m, e))
        strong.append(np.full(m, sun_r1 is None or abs(diff) >= STRONG_SHADE))
    if not pts:
        z2, z3 = np.zeros((0, 2)), np.zeros((0, 3))
        return EdgeStations(k, z3, z2, z2, np.zeros(0), np.zeros(0, int), np.zeros(0, bool))
    return EdgeStations(
        k, np.vstack(pts), np.vstack(uvs), np.vstack(nrm), np.concatenate(sgns),
        np.concatenate(eid), np.concatenate(strong),
    )  # fmt: skip


@dataclass(frozen=True)
class EdgePoints:
    """Sub-pixel edge points found at stations: the stations' data for those found."""

    camera: int
    points_body: FloatArray
    uv: FloatArray  # the edge points found
    normal: FloatArray
    edge: np.ndarray
    stations: int  # stations of strong edges searched (in the image)
    stations_per_edge: dict[int, int]
    strong: np.ndarray  # of the points found


def smoothed(image: np.ndarray) -> np.ndarray:
    """The image as float32, lightly blurred (the profiles' noise)."""
    return cv2.GaussianBlur(image.astype(np.float32), (0, 0), 1.0)


def edge_points(image: np.ndarray, st: EdgeStations, window_px: float) -> EdgePoints:
    """The gradient peak of the expected sign within ``window_px`` across each station."""
    h, w = image.shape[:2]
    offsets = np.arange(-window_px, window_px + 1e-9, STEP_PX, dtype=np.float32)
    margin = window_px + 2.0
    inside = np.all((st.uv > margin) & (st.uv < [w - 1 - margin, h - 1 - margin]), axis=1)
    per_edge = {int(e): int(np.sum(inside & (st.edge == e))) for e in np.unique(st.edge)}
    uv, n, sign = st.uv[inside], st.normal[inside], st.sign[inside]
    n_strong = int(np.sum(inside & st.strong))
    empty = EdgePoints(st.camera, np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 2)),
                       np.zeros(0, int), n_strong, per_edge, np.zeros(0, bool))  # fmt: skip
    if not len(uv):
        return empty
    t = np.stack([n[:, 1], -n[:, 0]], axis=1).astype(np.float32)
    base = (uv[:, None, None, :] + np.asarray(TANGENT_PX, np.float32)[None, :, None, None]
            * t[:, None, None, :]).astype(np.float32)  # fmt: skip
    grid = base + offsets[None, None, :, None] * n[:, None, None, :].astype(np.float32)
    flat = grid.reshape(-1, len(offsets), 2)
    prof = cv2.remap(image, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR)
    prof = prof.reshape(len(uv), len(TANGENT_PX), len(offsets)).mean(axis=1)
    g = (prof[:, 2:] - prof[:, :-2]) / (2.0 * STEP_PX)
    score = np.where(sign[:, None] != 0, g * sign[:, None], np.abs(g))
    i = np.argmax(score, axis=1)
    rows = np.arange(len(uv))
    best = score[rows, i]
    ok = (best >= MIN_CONTRAST) & (i > 0) & (i < g.shape[1] - 1)
    i_c = np.clip(i, 1, g.shape[1] - 2)
    y0, y1, y2 = score[rows, i_c - 1], score[rows, i_c], score[rows, i_c + 1]
    den = y0 - 2.0 * y1 + y2
    frac = np.where(np.abs(den) > 1e-9, 0.5 * (y0 - y2) / np.where(den == 0, 1, den), 0.0)
    d = offsets[1:-1][i_c] + np.clip(frac, -0.5, 0.5) * STEP_PX
    keep = ok
    return EdgePoints(
        st.camera,
        st.points_body[inside][keep],
        uv[keep] + d[keep, None] * n[keep],
        n[keep],
        st.edge[inside][keep],
        n_strong,
        per_edge,
        st.strong[inside][keep],
    )


@dataclass(frozen=True)
class BoxFit:
    pose: BoxPose
    rms_px: float  # of the inliers
    inliers: tuple[int, int]  # per image
    stations: tuple[int, int]
    edges_found: tuple[int, int]  # edges with half their stations inlying, per image
    directions: tuple[int, int]  # distinct image directions among those edges, per image
    covariance: FloatArray  # (6, 6): δt in Σ_R1, δθ in Σ_B
    photometric: float = float("nan")  # contour_detect.photometric_score, left image


def _residuals(
    cams: tuple[Camera, Camera], pose: BoxPose, pts: list[EdgePoints]
) -> tuple[FloatArray, FloatArray]:
    """Signed distances (px) of the points from the projected edges along their normals,
    and their Jacobian (n, 6) in (δt, δθ)."""
    res, jac = [], []
    for ep in pts:
        if not len(ep.uv):
            continue
        C = cams[ep.camera].C
        X = ep.points_body @ pose.R.T + pose.t
        x = X @ C[:, :3].T + C[:, 3]
        uv = x[:, :2] / x[:, 2:3]
        res.append(np.sum(ep.normal * (uv - ep.uv), axis=1))
        # d(uv)/dX = (C[:2, :3] − uv ⊗ C[2, :3]) / x2
        dX = (C[None, :2, :3] - uv[:, :, None] * C[None, 2:3, :3]) / x[:, 2, None, None]
        nd = np.einsum("ni,nij->nj", ep.normal, dX)  # (n, 3)
        # dX/dθ = −R [p]× : nd · (−R [p]×) = (R^T nd) × p ... as a row: −(nd R) [p]×
        a, b = ep.points_body, nd @ pose.R  # the rotation's part: p × (Rᵀ nd)
        rot = np.column_stack([
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ])  # fmt: skip
        jac.append(np.hstack([nd, rot]))
    if not res:
        return np.zeros(0), np.zeros((0, 6))
    return np.concatenate(res), np.vstack(jac)


def fit_box(
    cams: tuple[Camera, Camera], pose: BoxPose, pts: list[EdgePoints], iterations: int
) -> tuple[BoxPose, FloatArray, np.ndarray, FloatArray] | None:
    """Gauss–Newton with Huber weights from ``pose``; (pose, residuals, inlier mask,
    J^T W J) or None where too few points."""
    for it in range(iterations + 1):
        r, J = _residuals(cams, pose, pts)
        if len(r) < 12:
            return None
        sigma = max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 0.15)
        inl = np.abs(r) < 3.0 * sigma
        if it == iterations or inl.sum() < 12:
            break
        a = np.abs(r) / (HUBER_K * sigma)
        wts = np.where(a <= 1.0, 1.0, 1.0 / np.maximum(a, 1e-12)) * inl
        A = J.T @ (J * wts[:, None])
        try:
            dx = -np.linalg.solve(A + 1e-9 * np.trace(A) * np.eye(6), J.T @ (wts * r))
        except np.linalg.LinAlgError:
            return None
        pose = pose.moved(dx)
    return pose, r, inl, J[inl].T @ J[inl]


def summarise(
    cams: tuple[Camera, Camera],
    pose: BoxPose,
    pts: list[EdgePoints],
    r: FloatArray,
    inl: np.ndarray,
    JtJ: FloatArray,
) -> BoxFit:
    """The fit's scores: RMS, inliers and edges confirmed per image, and its covariance."""
    rms = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("inf")
    inliers, stations, found, dirs = [0, 0], [0, 0], [0, 0], [0, 0]
    pos = 0
    for ep in pts:
        n = len(ep.uv)
        mask = inl[pos : pos + n]
        pos += n
        k = ep.camera
        inliers[k] += int(np.sum(mask & ep.strong))
        stations[k] += ep.stations
        angles: list[float] = []
        for e, count in ep.stations_per_edge.items():
            sel = ep.edge == e
            if count and int(mask[sel].sum()) >= 0.5 * count:
                found[k] += 1
                nn = ep.normal[sel][0]
                angles.append(float(np.arctan2(nn[1], nn[0])) % np.pi)
        dirs[k] += _distinct(angles)
    dof = max(int(inl.sum()) - 6, 1)
    s2 = float(np.sum(r[inl] ** 2)) / dof
    try:
        cov: FloatArray = np.asarray(s2 * np.linalg.inv(JtJ), float)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.nan)
    return BoxFit(pose, rms, (inliers[0], inliers[1]), (stations[0], stations[1]),
                  (found[0], found[1]), (dirs[0], dirs[1]), cov)  # fmt: skip


def _distinct(angles: list[float], tol: float = np.radians(15.0)) -> int:
    kept: list[float] = []
    for a in angles:
        if all(min(abs(a - b), np.pi - abs(a - b)) > tol for b in kept):
            kept.append(a)
    return len(kept)
