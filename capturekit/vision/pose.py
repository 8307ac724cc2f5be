"""From six corners in each image to the support's pose: triangulation, frames and the
geometric sanity checks, the model check among them (shared by the algorithms)."""

from __future__ import annotations

import time

import numpy as np

from capturekit.core.camera.measurement import MeasurementStatus, PoseNoise, SupportMeasurement
from capturekit.core.camera.pinhole import project
from capturekit.core.camera.stereo import triangulate
from capturekit.core.config.sensing import VerifyConfig
from capturekit.core.spatial.frames import FloatArray
from capturekit.core.target.support import SupportFrames, frames_from_corner_points
from capturekit.errors import DegenerateGeometryError
from capturekit.vision.interface import VisionContext


class Timer:
    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, step: str) -> None:
        now = time.perf_counter()
        self.ms[step] = self.ms.get(step, 0.0) + (now - self._t) * 1e3
        self._t = now


def in_image(uv: np.ndarray, w: int, h: int, margin: float = 2.0) -> bool:
    """All points more than ``margin`` px inside the image (False if any is NaN)."""
    # Bounds of the (6, 2) points against the limits: the same test as comparing every
    # point, in four scalar comparisons (a NaN makes min and max NaN, and fails them).
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    return bool(
        lo[0] > margin and hi[0] < w - 1 - margin and lo[1] > margin and hi[1] < h - 1 - margin
    )


NEXT_VERTEX = [1, 2, 0]  # np.roll(Q, -1, axis=0) as an index
TOO_UNCERTAIN = "too uncertain"  # the detail of a pose refused by the precision test


def recognised(m: SupportMeasurement) -> bool:
    """Whether the support was found and its lines fit the model: an ``ok`` pose, or one
    refused only as too uncertain (its lines may still be tracked)."""
    return m.ok or m.detail.startswith(TOO_UNCERTAIN)


def pose_from_corners(
    ctx: VisionContext,
    uv_left: np.ndarray,
    uv_right: np.ndarray,
    thickness_correction: bool,
    timer: Timer,
    check_bar_widths: bool = False,
    inner_only: bool = False,
    max_residual: float = float("inf"),
    noise: PoseNoise | None = None,
) -> SupportMeasurement:
    """Triangulation (Eqs. 9–11), frames (Eqs. 18–31) and geometric sanity checks: the
    centre triangle's size always; the bars' widths (outer and inner corners as far apart as
    on the true frame, within 50 %) on request — the paper's method as published has only
    the first, and its Hough lines miss the second often (docs/vision.md).

    ``inner_only``: the outer corners are outside the images (close range); they are
    rebuilt from the inner triangle and the support's known bar width.

    ``max_residual``: the model check (``model_residual``), when the context has the
    model's corners: a pose whose corners lie farther from the model's than this fraction
    of the bars' width in the images (the median outer-to-inner corner distance, px) is
    ``degenerate``. A line on a wrong edge moves corners by about a bar width; noise moves
    them by a fraction of a pixel, at any range.
    """
    cal = ctx.calibration
    try:
        P = triangulate(cal.C_left, cal.C_right, uv_left, uv_right)
    except np.linalg.LinAlgError:
        return SupportMeasurement(
            MeasurementStatus.DEGENERATE, timings_ms=timer.ms, detail="no stereo depth"
        )
    if inner_only:
        P = outer_from_inner(P, ctx.corner_pair_distances_m)
    timer.lap("triangulate")
    try:
        frames, P, front = _support_frames(ctx, P, thickness_correction)
    except DegenerateGeometryError as exc:
        return SupportMeasurement(
            MeasurementStatus.DEGENERATE, timings_ms=timer.ms, detail=str(exc)
        )
    worst, worst_pair = _size_errors(ctx, frames.centre_triangle_xyz, P)
    residual = model_residual(ctx, frames.T_points_from_r2, front, uv_left, uv_right, inner_only)
    bar_px = _bar_width_px(uv_left, uv_right)
    timer.lap("frames")
    covariance = (
        noise.covariance(frames.T_points_from_r2) if noise is not None else np.full((6, 6), np.nan)
    )
    failed = _failed_check(
        worst, worst_pair, residual, residual > max_residual * bar_px, check_bar_widths
    ) or _too_uncertain(ctx, covariance, residual)
    if failed is not None:
        detail, residual_px = failed
        return SupportMeasurement(
            MeasurementStatus.DEGENERATE,
            corners_left_uv=uv_left,
            corners_right_uv=uv_right,
            timings_ms=timer.ms,
            detail=detail,
            residual_px=residual_px,
        )
    return SupportMeasurement(
        MeasurementStatus.OK,
        frames.T_points_from_r2,
        frames.T_points_from_cap,
        uv_left,
        uv_right,
        P,
        timer.ms,
        residual_px=residual,
        covariance=covariance,
    )


def _too_uncertain(
    ctx: VisionContext, covariance: np.ndarray, residual: float
) -> tuple[str, float] | None:
    """The verification's precision test (``vision.verify``) on a pose's covariance: a pose
    whose 1σ exceeds ``vision.verify.max_position_std_m`` or ``max_attitude_std_deg`` on
    some axis is no pose (it would be more than 2 cm or 2° off too often); the detail and
    the residual to report with it."""
    if not np.all(np.isfinite(covariance)):
        return None
    excess = beyond_precision(covariance, ctx.verify)
    return None if excess is None else (f"{TOO_UNCERTAIN}: {excess}", residual)


def beyond_precision(covariance: np.ndarray, config: VerifyConfig) -> str | None:
    """The precision test on a pose's 6×6 covariance: its largest 1σ in position and in
    attitude ("4.1 mm, 0.54°") where one exceeds ``config.max_position_std_m`` or
    ``max_attitude_std_deg``, else None."""
    sd = np.sqrt(np.diag(covariance))
    mm, deg = 1e3 * sd[:3].max(), np.degrees(sd[3:].max())
    if sd[:3].max() > config.max_position_std_m or deg > config.max_attitude_std_deg:
        return f"{mm:.1f} mm, {deg:.2f}°"
    return None


def _support_frames(
    ctx: VisionContext, P: np.ndarray, thickness_correction: bool
) -> tuple[SupportFrames, np.ndarray, np.ndarray]:
    """Σ_R2 and Σ_Cap of P1–P6 (Eqs. 18–31), the points, and the front faces' offset from
    the centre plane: with ``thickness_correction``, all moved back by half a thickness."""
    front = np.zeros(3)  # the front faces' offset from the centre plane
    frames = frames_from_corner_points(P)
    if thickness_correction:
        # The cameras see the bars' front faces, half a thickness in front of the centre
        # plane on which P1–P6 are defined: move the points back along the normal.
        shift = 0.5 * ctx.bar_thickness_m * frames.T_points_from_r2[:3, 0]
        P = P + shift[None, :]
        front = -shift
        # One shift of all six points moves both frames by it and turns neither: the
        # frames of the moved points, without computing Eqs. 18–31 again.
        frames = frames.translated(shift)
    return frames, P, front


def _size_errors(ctx: VisionContext, Q: np.ndarray, P: np.ndarray) -> tuple[float, float]:
    """The centre triangle's worst relative side error, and the bars' worst relative width
    error (0 where the true widths are unknown)."""
    # Never a wrong pose: the reconstructed centre triangle must have the support's size.
    Q_true = ctx.centre_triangle_xyz
    sides = np.linalg.norm(Q - Q[NEXT_VERTEX], axis=1)
    sides_true = np.linalg.norm(Q_true - Q_true[NEXT_VERTEX], axis=1)
    worst = float(np.max(np.abs(sides / sides_true - 1.0)))
    # … and its bars their width: outer and inner corners as far apart as on the frame.
    pairs = np.linalg.norm(P[0::2] - P[1::2], axis=1)
    pair_error = np.abs(pairs / ctx.corner_pair_distances_m - 1.0)
    worst_pair = float(np.max(pair_error)) if np.isfinite(pair_error).all() else 0.0
    return worst, worst_pair


def _bar_width_px(uv_left: np.ndarray, uv_right: np.ndarray) -> float:
    """The bars' width in the images: the median outer-to-inner corner distance (px)."""
    return float(
        np.median(
            np.linalg.norm(
                np.concatenate([uv_left[0::2] - uv_left[1::2], uv_right[0::2] - uv_right[1::2]]),
                axis=1,
            )
        )
    )


def _failed_check(
    worst: float,
    worst_pair: float,
    residual: float,
    off_model: bool,
    check_bar_widths: bool,
) -> tuple[str, float] | None:
    """The first failed sanity check's detail and the residual to report with it (NaN:
    none), or None: the model check, the bars' widths (on request), the centre triangle's size."""
    if off_model:
        return f"corners {residual:.1f} px from the model's", residual
    if check_bar_widths and worst_pair > 0.5:
        return f"bar widths off by {worst_pair:.0%}", float("nan")
    if worst > 0.1:
        return f"triangle sides off by {worst:.0%}", float("nan")
    return None


def model_residual(
    ctx: VisionContext,
    T_r1_from_r2: FloatArray,
    shift_xyz: FloatArray,
    uv_left: np.ndarray,
    uv_right: np.ndarray,
    inner_only: bool,
) -> float:
    """Largest pixel distance between the measured corners and the model's, placed at the
    measured pose and moved as the measured points were (``shift_xyz``: the front faces).

    Eqs. 18–31 build the pose from a few midpoints and differences of P1–P6; a wrong edge
    in one image or a line on a wrong feature moves the corners off the model's shape, which
    the size checks allow for up to 10 % and this check does not.
    """
    M = ctx.corners_r2_xyz
    if not np.isfinite(M).all():
        return float("nan")
    P = M @ T_r1_from_r2[:3, :3].T + T_r1_from_r2[:3, 3] + shift_xyz
    rows = slice(1, None, 2) if inner_only else slice(None)
    cal = ctx.calibration
    d = [
        np.linalg.norm(project(C, P[rows]) - uv[rows], axis=1)
        for C, uv in ((cal.C_left, uv_left), (cal.C_right, uv_right))
    ]
    return float(np.max(np.concatenate(d)))


def outer_from_inner(P: np.ndarray, pair_distances_m: np.ndarray) -> np.ndarray:
    """P1–P6 with the outer corners P1, P3, P5 rebuilt from the inner ones P2, P4, P6.

    The inner, centre-line and outer triangles of a frame of bars of constant width are
    parallel offsets of one another: each outer corner lies on the inner triangle's outward
    angle bisector, at the known outer-to-inner distance w / sin(α/2).
    """
    inner = P[1::2]
    out = P.copy()
    for k in range(3):
        e1 = inner[(k + 1) % 3] - inner[k]
        e2 = inner[(k + 2) % 3] - inner[k]
        bisector = e1 / np.linalg.norm(e1) + e2 / np.linalg.norm(e2)
        out[2 * k] = inner[k] - pair_distances_m[k] * bisector / np.linalg.norm(bisector)
    return out
