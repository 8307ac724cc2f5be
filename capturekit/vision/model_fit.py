"""The support's pose fitted to the edges of both images at once (model-based estimation).

Each image's six lines are measured (``refine.sample_lines``) as edge points; a line's points
weigh on the pose through two virtual points, centre ± spread along the line
(``LineSamples``), each at its signed distance from the model's line. The model's line is
the projection of the support's edge the camera sees: the front face's edge, moved towards
the back face by the visible side wall's fraction (``walls``). The six-degree-of-freedom
pose of Σ_R2 in Σ_R1 minimises the weighted squares of these distances over both images
(Gauss–Newton, analytic Jacobian): the rigid model ties the twelve lines together, which the
corner triangulation of Eqs. 9–11 and 18–31 does not, and the information of every edge
point is used. The fit also gives the pose's covariance, and each line's residual, which
the verification (``verify``) tests against the pixel noise propagated to it.

The pose is parametrised as the navigation filter's residual (``sweep.pose_error_vector``):
T = (R · Exp(δr), p + δp), δp in Σ_R1, δr in Σ_R2's axes, so that the covariance is the one
the filter uses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.spatial.frames import FloatArray
from capturekit.vision.refine import LineSamples
from capturekit.vision.steps import LINE_NAMES, SEGMENTS, intersect_arrays
from capturekit.vision.walls import (
    SEPARATED_PX,
    Illumination,
    edge_shift_px,
    wall_normals,
    wall_steps,
)

_ENDS = np.array([SEGMENTS[name] for name in LINE_NAMES])  # (6, 2) corner indices
MIN_EDGE_POINTS = 6
MIN_SCATTER_PX = 0.02  # a line's points never scatter less (quantisation of the images)


@dataclass(frozen=True)
class SupportModel:
    """What the fit knows of the support: P1–P6 on its centre plane in Σ_R2 (m), the bars'
    thickness, and the stereo pair (the calibrated C_L, C_R and the cameras' centres); and
    what it derives from them once (``of``): the plane's normal, the bars' width, each
    line's end corners and the outward normal of its side wall, all in Σ_R2."""

    corners_r2: FloatArray  # (6, 3)
    thickness_m: float
    C: FloatArray  # (2, 3, 4): left, right
    centres_r1: FloatArray  # (2, 3)
    # The panel's clearance beyond the right bar's outer edge (0: no panel there).
    panel_gap_m: float = 0.0
    # The target's bus, which may hide part of the support: a box of this size (m; zeros:
    # none known) about the origin of the frame T_bus_from_r2 maps Σ_R2 points into.
    bus_size_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    T_bus_from_r2: FloatArray = field(default_factory=lambda: np.eye(4))
    normal_r2: FloatArray = field(default_factory=lambda: np.zeros(3))  # Σ_R2's x axis
    bar_width_m: float = 0.0
    ends_r2: FloatArray = field(default_factory=lambda: np.zeros((6, 2, 3)))  # line ends
    walls_r2: FloatArray = field(default_factory=lambda: np.zeros((6, 3)))  # outward normals

    @classmethod
    def of(
        cls,
        corners_r2: FloatArray,
        thickness_m: float,
        cal: StereoCalibration,
        panel_gap_m: float = 0.0,
        bus: tuple[FloatArray, FloatArray] | None = None,
    ) -> SupportModel:
        """``bus``: its size (m) and T_bus_from_r2, when known."""
        size, T = bus if bus is not None else (np.zeros(3), np.eye(4))
        P = np.asarray(corners_r2, float)
        n = np.cross(P[2] - P[0], P[4] - P[0])
        n /= np.linalg.norm(n)
        edge = (P[2] - P[0]) / np.linalg.norm(P[2] - P[0])
        across = P[1] - P[0]
        return cls(
            P,
            float(thickness_m),
            np.stack([cal.C_left, cal.C_right]),
            np.stack([cal.T_r1_from_left[:3, 3], cal.T_r1_from_right[:3, 3]]),
            float(panel_gap_m),
            np.asarray(size, float),
            np.asarray(T, float),
            n,
            float(np.linalg.norm(across - (across @ edge) * edge)),
            P[_ENDS],
            wall_normals(P, n),
        )


@dataclass(frozen=True)
class ModelLines:
    """The model's edges as both cameras see them at one pose: the 3-D end points of each
    line in Σ_R2 (2, 6, 2, 3), their pixels (2, 6, 2, 2), the lines in array form (normals
    (2, 6, 2), offsets (2, 6)) and their corners (2, 6, 2), for sampling the next image, the
    offsets (2, 6, 2: low, high; px, towards the bar) about each line within which refine
    may look for it (where a wide side wall makes two edges, only about the one the model
    chose), and the corners of the face the cameras see."""

    ends_r2: FloatArray
    ends_uv: FloatArray
    normals: FloatArray
    offsets: FloatArray
    corners_uv: FloatArray
    window: FloatArray
    face_r2: FloatArray  # (6, 3) P1–P6 of the face the cameras see, in Σ_R2
    face_uv: FloatArray  # (2, 6, 2) their pixels


# Where a wide wall's two steps are two edges, the back one is taken when the wall is lit
# nearly as the face or more (θ = atan2(h2, h1) below this: h2 = b_face − b_wall is then the
# smaller step), else the front one, which the background behind the bar does not change.
BACK_EDGE_THETA = np.arctan2(0.3, 0.7)
# Above this θ a wide wall's back step is too faint to be taken for the edge: no window.
FAINT_WALL_THETA = np.arctan2(0.85, 0.15)
SEARCH_PX = 4.0  # refine's offsets reach ± this


def _rotation(T: FloatArray) -> FloatArray:
    return np.asarray(T[:3, :3])


def _lines_of(uv: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Normals (..., 2) and offsets (...) of the lines through end points (..., 2, 2)."""
    d = uv[..., 1, :] - uv[..., 0, :]
    normals = _perp(d)
    with np.errstate(divide="ignore", invalid="ignore"):
        normals /= np.sqrt(normals[..., 0] ** 2 + normals[..., 1] ** 2)[..., None]
    a = uv[..., 0, :]
    return normals, normals[..., 0] * a[..., 0] + normals[..., 1] * a[..., 1]


def _perp(d: FloatArray) -> FloatArray:
    """(−d_y, d_x) of 2-vectors (..., 2): the normal of a direction, Line's convention."""
    out = np.empty_like(d)
    out[..., 0] = -d[..., 1]
    out[..., 1] = d[..., 0]
    return out


def model_lines(
    model: SupportModel, T_r1_from_r2: FloatArray, light: Illumination | None
) -> ModelLines:
    """The model's twelve lines (six per camera) at a pose, side walls included: each line
    at refine's peak between its front and back edges (``walls.edge_shift_px``), or, where
    the wall is wider than ``walls.SEPARATED_PX``, on the edge of the larger step, with a
    search window that keeps refine off the other one."""
    R, p = _rotation(T_r1_from_r2), np.asarray(T_r1_from_r2[:3, 3])
    # The cameras see the face towards them: the back face is away from them.
    away_r2 = _away_r2(model, R, p)
    face_r2 = model.corners_r2 - 0.5 * model.thickness_m * away_r2
    front_ends = face_r2[_ENDS]  # (6, 2, 3)
    window = np.empty((2, len(LINE_NAMES), 2))
    window[..., 0], window[..., 1] = -SEARCH_PX, SEARCH_PX
    if light is None:
        ends = np.broadcast_to(front_ends, (2, *front_ends.shape)).copy()
        uv = _project(model.C, ends @ R.T + p)
    else:
        # Front and back ends of every line, both cameras, in one projection.
        both = np.stack([front_ends, front_ends + model.thickness_m * away_r2])
        uv_both = _project(model.C, np.broadcast_to(both @ R.T + p, (2, *both.shape)))
        front_uv, back_uv = uv_both[:, 0], uv_both[:, 1]  # (2, 6, 2 ends, 2)
        theta = wall_steps(
            model.corners_r2, model.walls_r2, model.centres_r1, (R, p), away_r2, light
        )
        # The wall's width: its back edge's distance from the front edge, across the line.
        d = front_uv[:, :, 1] - front_uv[:, :, 0]
        across = _perp(d)
        with np.errstate(divide="ignore", invalid="ignore"):
            across /= np.sqrt(across[..., 0] ** 2 + across[..., 1] ** 2)[..., None]
        shift = (back_uv - front_uv).mean(axis=2)
        width = np.abs(across[..., 0] * shift[..., 0] + across[..., 1] * shift[..., 1])
        separated = width >= SEPARATED_PX
        back = separated & (theta < BACK_EDGE_THETA)
        blurred = edge_shift_px(width, theta) / np.maximum(width, 1e-9)
        g = np.where(separated, back.astype(float), blurred)[..., None, None]
        ends = front_ends[None] + g * model.thickness_m * away_r2
        uv = front_uv + g * (back_uv - front_uv)
        # Keep refine off the other step, half the wall's width away.
        guard = separated & (theta <= FAINT_WALL_THETA) & (theta >= 0.0)
        window[..., 0] = np.where(guard & ~back, -0.5 * width, window[..., 0])
        window[..., 1] = np.where(guard & back, 0.5 * width, window[..., 1])
    normals, offsets = _lines_of(uv)
    if model.panel_gap_m > 0.0:
        # The panel's edge (a grid line) lies the gap beyond the right bar's outer edge: keep
        # refine within half of it, on the bar's side.
        mid_inner = uv[:, 1].mean(axis=1)
        bar_px = np.abs(np.einsum("cj,cj->c", normals[:, 0], mid_inner) - offsets[:, 0])
        gap_px = bar_px * model.panel_gap_m / model.bar_width_m
        window[:, 0, 0] = np.maximum(window[:, 0, 0], -np.maximum(0.5 * gap_px, 1.0))
    corners, _ = intersect_arrays(normals, offsets)
    face_uv = _project(model.C, np.broadcast_to(face_r2 @ R.T + p, (2, 6, 3)))
    return ModelLines(ends, uv, normals, offsets, corners, window, face_r2, face_uv)


def _away_r2(model: SupportModel, R: FloatArray, p: FloatArray) -> FloatArray:
    """The support's normal in Σ_R2 that points away from the cameras (to the back face)."""
    n_r2 = model.normal_r2
    towards = model.centres_r1.mean(axis=0) - (R @ model.corners_r2.mean(axis=0) + p)
    return -n_r2 if float((R @ n_r2) @ towards) > 0 else n_r2


def reprojected(model: SupportModel, lines: ModelLines, T_r1_from_r2: FloatArray) -> ModelLines:
    """``lines`` moved to another pose: the same edges of the model (their side-wall shifts
    and search windows as they were), projected from there. ``model_lines`` for a pose
    near the one ``lines`` were made for, at a fraction of its cost."""
    R, p = _rotation(T_r1_from_r2), np.asarray(T_r1_from_r2[:3, 3])
    # The lines' ends and the face's corners in one projection.
    points = np.concatenate(
        [lines.ends_r2.reshape(2, -1, 3), np.broadcast_to(lines.face_r2, (2, 6, 3))], axis=1
    )
    both = _project(model.C, points @ R.T + p)
    uv = both[:, :-6].reshape(lines.ends_uv.shape)
    normals, offsets = _lines_of(uv)
    corners, _ = intersect_arrays(normals, offsets)
    return ModelLines(
        lines.ends_r2, uv, normals, offsets, corners, lines.window, lines.face_r2, both[:, -6:]
    )


def _project(C: FloatArray, X_r1: FloatArray) -> FloatArray:
    """Pixels (2, ..., 2) of points (2, ..., 3), camera c's through C[c]."""
    flat = X_r1.reshape(2, -1, 3)
    h = flat @ np.swapaxes(C[:, :, :3], 1, 2) + C[:, None, :, 3]
    return np.asarray((h[..., :2] / h[..., 2:3]).reshape(*X_r1.shape[:-1], 2))


@dataclass(frozen=True)
class PoseFit:
    """The fitted pose, the lines it was fitted about, each line's residual (2, 6): the
    larger distance of its two virtual points from the model's line (px, NaN where the line
    was not used), its expected 1σ (px: its edge points' scatter and the model's error), and
    the weighted sum of squared residuals with its degrees of freedom."""

    T_r1_from_r2: FloatArray
    lines: ModelLines
    residual_px: FloatArray
    sigma_px: FloatArray
    chi2: float
    dof: int
    used: FloatArray  # (2, 6) bool: the lines the fit used
    jacobian_w: FloatArray  # (2, 6, 2, 6): the virtual points' residuals' Jacobian / σ
    distances_px: FloatArray  # (2, 6, 2): the virtual points' signed distances

    @property
    def covariance(self) -> FloatArray:
        """(6×6) of (δp in Σ_R1, m; δr in Σ_R2's axes, rad) from the lines' 1σ."""
        J = self.jacobian_w.reshape(-1, 6)
        return np.asarray(np.linalg.inv(J.T @ J))


def line_errors(lines: ModelLines, model_error_px: float, locked_error_px: float) -> FloatArray:
    """(2, 6) each line's 1σ model error (px): ``model_error_px`` for every line, and
    ``locked_error_px`` more (in quadrature) for a line that runs along the pixel rows or
    columns. The images quantise an edge's place within its pixel (the coverage of a few
    samples per pixel); along a slanted line that place runs through every phase and the
    error averages out, along a line that crosses fewer than one pixel of the other axis
    it is the same all along. ``lines.ends_uv`` give each line's direction and length."""
    d = lines.ends_uv[..., 1, :] - lines.ends_uv[..., 0, :]
    cycles = np.minimum(np.abs(d[..., 0]), np.abs(d[..., 1]))  # pixels crossed sideways
    locked = np.clip(1.0 - cycles, 0.0, 1.0)
    return np.asarray(np.hypot(model_error_px, locked_error_px * locked))


def line_weights(
    samples: LineSamples, model_error_px: FloatArray | float
) -> tuple[FloatArray, np.ndarray]:
    """Each line's 1σ (px) of its virtual points' distance, and whether it is used.

    A line's points scatter by ``across_std`` about it; the virtual points stand for
    ``used`` / 2 points each; the model's own error of the line (``line_errors``) adds in
    quadrature: a line is never more certain than the model it is compared with."""
    used = samples.used >= MIN_EDGE_POINTS
    stat = np.maximum(samples.across_std, MIN_SCATTER_PX) / np.sqrt(
        np.maximum(samples.used, 1) / 2.0
    )
    return np.hypot(stat, model_error_px), used


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """a × b over the last axis (broadcast), without ``np.cross``'s axis handling."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _residuals(
    C: FloatArray, ends_r2: FloatArray, T: FloatArray, E: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The signed distances (2, 6, 2) of the virtual points E (2, 6, 2, 2) from the lines
    through the projected end points ``ends_r2`` (2, 6, 2, 3) at the pose T, and their
    Jacobian (2, 6, 2, 6) with respect to (δp, δr)."""
    R, p = _rotation(T), T[:3, 3]
    X = ends_r2 @ R.T + p
    M = C[:, None, None, :, :3]  # (2, 1, 1, 3, 3)
    h = (X[..., None, :] * M).sum(axis=-1) + C[:, None, None, :, 3]  # (2, 6, 2 ends, 3)
    uv = h[..., :2] / h[..., 2:3]
    # d(uv)/dX: (C_i − uv_i C_2) / h_2, rows i = 0, 1.
    A = (M[..., :2, :] - uv[..., :, None] * M[..., 2:3, :]) / h[..., 2:3, None]
    a, b = uv[:, :, 0], uv[:, :, 1]  # (2, 6, 2)
    D = b - a
    L = np.sqrt(D[..., 0] ** 2 + D[..., 1] ** 2)[..., None, None]  # (2, 6, 1, 1)
    g = E - a[:, :, None, :]  # (2, 6, 2 virtual, 2)
    Dv = D[:, :, None, :]
    d = (Dv[..., 0] * g[..., 1] - Dv[..., 1] * g[..., 0]) / L[..., 0]
    # ∂d/∂a and ∂d/∂b of d = (D × g) / |D|, D = b − a, g = E − a.
    DD = Dv * (d[..., None] / L**2)
    dd_b = -_perp(g) / L - DD  # (g_y, −g_x) / |D| − d D / |D|²
    dd_a = -_perp(Dv) / L - dd_b
    # Through each end point: ∂d/∂X = ∂d/∂uv · A (the δp part); dX/dδr = −R [X_r2]×, so the
    # δr part is X_r2 × (∂d/∂X · R).
    J_p = dd_a @ A[:, :, 0] + dd_b @ A[:, :, 1]  # (2, 6, 2 virtual, 3)
    J_r = _cross(ends_r2[:, :, 0, None, :], (dd_a @ A[:, :, 0]) @ R) + _cross(
        ends_r2[:, :, 1, None, :], (dd_b @ A[:, :, 1]) @ R
    )
    return d, np.concatenate([J_p, J_r], axis=-1)


def virtual_points(samples: LineSamples) -> FloatArray:
    """Each line's two virtual points, centre ± along_std · direction (K, 6, 2, 2)."""
    t = samples.directions * samples.along_std[..., None]
    out = np.empty((*t.shape[:-1], 2, 2))
    out[..., 0, :] = samples.centre - t
    out[..., 1, :] = samples.centre + t
    return out


def fit_pose(
    model: SupportModel,
    lines: ModelLines,
    samples: LineSamples,
    T_start: FloatArray,
    iterations: int = 1,
    model_error_px: FloatArray | float = 0.0,
    use: np.ndarray | None = None,
) -> PoseFit | None:
    """``iterations`` Gauss–Newton steps from ``T_start`` on the lines of both images
    (``samples``, K = 2), measured about the model's ``lines`` at ``T_start`` (their
    side-wall shifts are kept: they change little with the small steps of a fit); the
    distances after the last step are its linearisation (exact to the step's square).
    Each line weighs by its 1σ with the model's error (``line_weights``: ``model_error_px``,
    e.g. ``line_errors``). ``use`` (2, 6) restricts the lines. None where the lines do not
    determine the pose (fewer than six constraints, singular, or not finite)."""
    sigma, used = line_weights(samples, model_error_px)
    if use is not None:
        used = used & use
    w = np.where(used, 1.0 / sigma, 0.0)[..., None]  # (2, 6, 1) per virtual point
    dof = 2 * int(used.sum()) - 6
    if dof < 0:
        return None
    E = virtual_points(samples)
    T = np.array(T_start, float)
    d = J = Jw = None
    for _ in range(max(iterations, 1)):
        with np.errstate(divide="ignore", invalid="ignore"):
            d, J = _residuals(model.C, lines.ends_r2, T, E)
        if not (np.isfinite(d[used]).all() and np.isfinite(J[used]).all()):
            return None  # the model's lines collapse at this pose (far off, or behind)
        d, J = np.where(used[..., None], d, 0.0), np.where(used[..., None, None], J, 0.0)
        Jw = J * w[..., None]
        flat = Jw.reshape(-1, 6)
        try:
            step = np.asarray(-np.linalg.solve(flat.T @ flat, flat.T @ (d * w).reshape(-1)), float)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(step)):
            return None
        T = _apply(T, step)
        d = d + J @ step
    assert d is not None and Jw is not None
    r = (d * w).reshape(-1)
    residual = np.where(used, np.abs(d).max(axis=-1), np.nan)
    if not np.all(np.isfinite(T)):
        return None
    return PoseFit(T, lines, residual, sigma, float(r @ r), dof, used, Jw, d)


def _apply(T: FloatArray, step: FloatArray) -> FloatArray:
    """(R · Exp(δr), p + δp): Exp by Rodrigues' formula (scipy's costs ~20 µs a call)."""
    out = np.array(T, float)
    out[:3, 3] = T[:3, 3] + step[:3]
    r = step[3:]
    angle = float(np.sqrt(r @ r))
    if angle < 1e-12:
        return out
    k = r / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    E = np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)
    out[:3, :3] = T[:3, :3] @ E
    return out
