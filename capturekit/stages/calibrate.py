"""Stage ``calibrate``: emulated calibration of the base stereo pair (Section 4.2.5).

Renders the circular marker board at ``calibration.views`` known poses in Σ_R1 for both
base cameras, finds the markers (``cv2.findCirclesGrid``, then sub-pixel ellipse fits),
calibrates each camera (``cv2.calibrateCamera``), refines K and the camera's pose in Σ_R1
on the fixture's known marker positions, relates the pair (``cv2.stereoCalibrate``) and
writes ``calibration.json`` with C_L, C_R in the paper's normalized form (Eqs. 7–8).
docs/calibration.md has the method and the figures.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.core.camera.calibration import (
    StereoCalibration,
    board_poses,
    canonical_grid_order,
    circle_centre_shift_px,
    conic_centre,
    marker_points_board,
    refine_marker_centres,
    reprojection_difference_px,
    rotation_angle_deg,
    true_calibration,
)
from capturekit.core.camera.noise import add_noise, frame_rng, quantize
from capturekit.core.camera.pinhole import PinholeCamera, project
from capturekit.core.camera.stereo import triangulate
from capturekit.core.config.scenario import Scenario
from capturekit.core.spatial.frames import FloatArray, invert_transform, transform
from capturekit.errors import CaptureKitError
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.calibration import write_calibration
from capturekit.stages._common import progress, record_stage

log = logging.getLogger(__name__)

CALIBRATION_JSON = catalog.CALIBRATION_JSON.path
POSE_STREAM = 0xCA1B
"""Entropy word of the board-pose random stream: SeedSequence([seed, POSE_STREAM])."""
FRAME_BASE = 1 << 30
"""View k's image noise is frame_rng(seed, FRAME_BASE + k, camera): clear of the frame
indices of the mission's images, so no calibration image shares a noise field with one."""
MIN_VIEWS = 6
"""Fewest views seen by both cameras accepted for a calibration."""
MAX_HOMOGRAPHY_RESIDUAL_PX = 1.0
"""A planar grid's image is a homography of it: a worse fit is a wrong detection."""
MAX_HOMOGRAPHY_RESIDUAL_DISTORTED_PX = 5.0
"""With lens distortion the grid's image is a homography only up to the distortion's
curvature (a few px at the image edges for |k1| ~ 0.1): a looser check."""
MAX_FIXTURE_RMS_PX = 1.0
"""A fixture fit worse than this means detections and board poses disagree."""


@dataclass(frozen=True)
class CalibrateConfig:
    """Inputs of ``calibrate``: the resolved scenario and where the run lives."""

    scenario: Scenario
    run_dir: Path
    quiet: bool = False


@dataclass(frozen=True)
class CalibrateResult:
    run_dir: Path
    calibration: StereoCalibration
    views_used: int
    wall_time_s: float
    errors: dict[str, Any] = field(default_factory=dict)

    @property
    def calibration_path(self) -> Path:
        return self.run_dir / CALIBRATION_JSON


def _no_distortion(cv2: Any) -> int:
    # The camera model has no lens distortion: fix it at zero rather than fit noise.
    # fx, fy, cx, cy stay free (no aspect-ratio or principal-point constraint).
    return int(cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST)


def _distortion_flags(cv2: Any, distorted: bool) -> int:
    """Calibration flags: the distortion fixed at zero for the ideal pinhole; for a lens
    with distortion k1, k2, p1, p2 are estimated and k3 stays fixed at zero (the markers
    reach r ≈ 0.35 of the normalized image, where k3·r⁶ is 0.002·k3 and k3 would only
    trade off against k1 and k2)."""
    return int(cv2.CALIB_FIX_K3) if distorted else _no_distortion(cv2)


def _criteria(cv2: Any) -> tuple[int, int, float]:
    return (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)


def _grid_indices(rows: int, cols: int) -> FloatArray:
    r, c = np.mgrid[0:rows, 0:cols]
    return np.column_stack([c.ravel(), r.ravel()]).astype(float)


def detect_markers(
    cv2: Any,
    image: np.ndarray,
    rows: int,
    cols: int,
    radius_over_spacing: float,
    max_homography_residual_px: float = MAX_HOMOGRAPHY_RESIDUAL_PX,
) -> FloatArray | None:
    """Sub-pixel marker centres (rows·cols, 2) in board order, or None if not found."""
    # The blob detector behind findCirclesGrid thresholds at fixed levels: on images with
    # σ = 20 grey levels of noise per pixel, a light blur keeps the blobs whole.
    blurred = cv2.GaussianBlur(image, (0, 0), 1.0)
    found, centres = cv2.findCirclesGrid(blurred, (cols, rows), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    if not found:
        return None
    coarse = canonical_grid_order(centres.reshape(-1, 2), rows, cols)
    fine = refine_marker_centres(image, coarse, rows, cols, radius_over_spacing)
    if not np.all(np.isfinite(fine)):
        return None
    grid = _grid_indices(rows, cols)
    H, _ = cv2.findHomography(grid, fine, 0)
    if H is None:
        return None
    pred = np.column_stack([grid, np.ones(len(grid))]) @ H.T
    if np.linalg.norm(pred[:, :2] / pred[:, 2:] - fine, axis=1).max() > max_homography_residual_px:
        return None
    return fine


def _pose(cv2: Any, rvec: np.ndarray, tvec: np.ndarray) -> FloatArray:
    return transform(cv2.Rodrigues(rvec)[0], np.asarray(tvec, float).ravel())


def _calibrate_planar(
    cv2: Any,
    pixels: list[FloatArray],
    size: tuple[int, int],
    pts_board: FloatArray,
    radius_m: float,
    distorted: bool = False,
) -> tuple[float, FloatArray, list[FloatArray], FloatArray]:
    """Zhang's calibration, board poses free: (rms, K, perspective-corrected centres, dist)."""
    obj = [pts_board.astype(np.float32)] * len(pixels)
    flags = _distortion_flags(cv2, distorted)
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
        obj,
        [p.astype(np.float32) for p in pixels],
        size,
        None,
        np.zeros(5),
        flags=flags,
        criteria=_criteria(cv2),
    )
    # Detectors measure the centre of each marker's image ellipse, off the image of the
    # marker's centre by up to ~0.03 px here (Heikkilä 2000): correct with this first
    # estimate and calibrate again.
    if not distorted:
        corrected = [
            p + circle_centre_shift_px(K, _pose(cv2, rv, tv), pts_board, radius_m)
            for p, rv, tv in zip(pixels, rvecs, tvecs, strict=True)
        ]
        rms, K, dist, *_ = cv2.calibrateCamera(
            obj,
            [p.astype(np.float32) for p in corrected],
            size,
            K,
            np.zeros(5),
            flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS,
            criteria=_criteria(cv2),
        )
        return float(rms), np.asarray(K, float), corrected, np.zeros(5)
    # Through a distorting lens the marker's image is no longer an ellipse, and the centre
    # of the conic the detector fits to its outline moves further (by up to ~0.02 px for
    # k1 = -0.08): the shift is computed from the imaged outline itself, twice.
    for _ in range(2):
        corrected = [
            p + _distorted_centre_shift_px(cv2, K, dist, rv, tv, pts_board, radius_m)
            for p, rv, tv in zip(pixels, rvecs, tvecs, strict=True)
        ]
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
            obj,
            [p.astype(np.float32) for p in corrected],
            size,
            K,
            np.asarray(dist, float).ravel()[:5].copy(),
            flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS,
            criteria=_criteria(cv2),
        )
    return float(rms), np.asarray(K, float), corrected, np.asarray(dist, float).ravel()[:5]


def _distorted_centre_shift_px(
    cv2: Any,
    K: FloatArray,
    dist: FloatArray,
    rvec: np.ndarray,
    tvec: np.ndarray,
    pts_board: FloatArray,
    radius_m: float,
    samples: int = 64,
) -> FloatArray:
    """Image of each marker's centre minus the centre of the conic fitted to its imaged
    outline (what ``refine_marker_centres`` measures), under the lens distortion."""
    ang = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    ring = radius_m * np.column_stack([np.cos(ang), np.sin(ang), np.zeros(samples)])
    outline = (pts_board[:, None, :] + ring[None]).reshape(-1, 3)
    d = np.asarray(dist, float).ravel()[:5]
    uv_out = cv2.projectPoints(outline, rvec, tvec, K, d)[0].reshape(len(pts_board), samples, 2)
    uv_c = cv2.projectPoints(pts_board, rvec, tvec, K, d)[0].reshape(-1, 2)
    return np.asarray(uv_c - np.array([conic_centre(o) for o in uv_out]))


def _fit_to_fixture(
    cv2: Any,
    K: FloatArray,
    points_r1: FloatArray,
    pixels: FloatArray,
    size: tuple[int, int],
    dist: FloatArray | None = None,
) -> tuple[float, FloatArray, FloatArray, FloatArray]:
    """(rms, K, T_r1_from_camera, dist) fitted to every marker at its known Σ_R1 position
    (the distortion too, from ``dist``, when given; else fixed at zero).

    The union of the board poses is a 3-D control field about 1 m deep: K and the camera's
    pose in Σ_R1 (10 parameters) are fitted to all of it at once, from the planar K
    (calibrateCamera needs an intrinsic guess for a non-planar object).
    """
    distorted = dist is not None
    rms, K, d, rvecs, tvecs = cv2.calibrateCamera(
        [points_r1.astype(np.float32)],
        [pixels.astype(np.float32)],
        size,
        K.copy(),
        np.asarray(dist, float).copy() if distorted else np.zeros(5),
        flags=_distortion_flags(cv2, distorted) | cv2.CALIB_USE_INTRINSIC_GUESS,
        criteria=_criteria(cv2),
    )
    T = invert_transform(_pose(cv2, rvecs[0], tvecs[0]))
    return float(rms), np.asarray(K, float), T, np.asarray(d, float).ravel()[:5]


def check_points_r1(scenario: Scenario) -> FloatArray:
    """3-D points 2–6 m ahead of the rig inside both fields of view (the error grid)."""
    truth = true_calibration(scenario)
    cam = PinholeCamera.from_config(scenario.cameras)
    x, y, z = np.meshgrid(
        np.linspace(2.0, 6.0, 5), np.linspace(-0.3, 0.3, 7), np.linspace(-0.25, 0.25, 5)
    )
    P = np.column_stack([x.ravel(), (y * x).ravel(), (z * x).ravel()])
    keep = np.ones(len(P), bool)
    for C in (truth.C_left, truth.C_right):
        uv = project(C, P)
        keep &= (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width_px - 1)
        keep &= (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height_px - 1)
    return P[keep]


def _camera_model(calib: StereoCalibration, side: str) -> tuple[FloatArray, ...]:
    if side == "left":
        return calib.K_left, calib.T_r1_from_left, calib.C_left
    return calib.K_right, calib.T_r1_from_right, calib.C_right


def calibration_errors(
    scenario: Scenario, calib: StereoCalibration, R_stereo: FloatArray, T_stereo_m: FloatArray
) -> dict[str, Any]:
    """How far the calibration is from the true model, and how self-consistent it is."""
    truth = true_calibration(scenario)
    P = check_points_r1(scenario)
    out: dict[str, Any] = {}
    for side in ("left", "right"):
        K, T, C = _camera_model(calib, side)
        K0, T0, C0 = _camera_model(truth, side)
        fx, fy = K[0, 0] / K0[0, 0] - 1.0, K[1, 1] / K0[1, 1] - 1.0
        d = reprojection_difference_px(C, C0, P)
        out[side] = {
            "fx_rel_error": float(fx),
            "fy_rel_error": float(fy),
            "focal_rel_error": float(max(abs(fx), abs(fy))),
            "principal_point_error_px": [float(K[0, 2] - K0[0, 2]), float(K[1, 2] - K0[1, 2])],
            "position_error_m": float(np.linalg.norm(T[:3, 3] - T0[:3, 3])),
            "rotation_error_deg": rotation_angle_deg(T[:3, :3], T0[:3, :3]),
            "C_vs_true_px": {"mean": float(d.mean()), "max": float(d.max())},
        }
        if calib.distorted or truth.distorted:
            dist = calib.dist_left if side == "left" else calib.dist_right
            dist0 = truth.dist_left if side == "left" else truth.dist_right
            out[side]["dist_error"] = (np.asarray(dist) - np.asarray(dist0)).tolist()
    X = triangulate(
        calib.C_left, calib.C_right, project(truth.C_left, P), project(truth.C_right, P)
    )
    dX = np.linalg.norm(X - P, axis=1)
    out["check_points"] = {
        "count": len(P),
        "x_range_m": [float(P[:, 0].min()), float(P[:, 0].max())],
        "triangulation_error_m": {"mean": float(dX.mean()), "max": float(dX.max())},
    }
    out["baseline_error_m"] = calib.baseline_m - truth.baseline_m
    # stereoCalibrate's relative pose against the one the fixture fits imply.
    T_right_from_left = invert_transform(calib.T_r1_from_right) @ calib.T_r1_from_left
    out["stereo_vs_fixture"] = {
        "rotation_deg": rotation_angle_deg(R_stereo, T_right_from_left[:3, :3]),
        "translation_m": float(np.linalg.norm(T_stereo_m - T_right_from_left[:3, 3])),
    }
    return out


def calibrate(config: CalibrateConfig) -> CalibrateResult:
    """Calibrate the base stereo pair from rendered marker images; write calibration.json."""
    import cv2  # heavy: imported only here

    from capturekit.render.renderer import Renderer, RenderItem

    scenario, run_dir = config.scenario, ensure_run_folder(config.run_dir)
    t_start = time.perf_counter()
    cal, seed = scenario.calibration, scenario.seed
    truth = true_calibration(scenario)
    camera = PinholeCamera.from_config(scenario.cameras)
    size = (camera.width_px, camera.height_px)
    try:
        poses = board_poses(
            scenario, np.random.default_rng(np.random.SeedSequence([seed, POSE_STREAM]))
        )
    except ValueError as exc:
        raise CaptureKitError(str(exc)) from None
    pts_board = marker_points_board(cal)
    radius_m = 0.5 * cal.diameter
    distorted = scenario.cameras.distorted
    max_h_px = MAX_HOMOGRAPHY_RESIDUAL_DISTORTED_PX if distorted else MAX_HOMOGRAPHY_RESIDUAL_PX

    # The cameras sit where the model mounts them; the board where the fixture puts it.
    views: list[int] = []
    pixels: tuple[list[FloatArray], list[FloatArray]] = ([], [])
    renderer = Renderer(scenario, camera)
    try:
        renderer.add_calibration_board(cal.rows, cal.cols, cal.spacing, cal.diameter, cal.margin)
        with progress(len(poses), "calibrate", "view", config.quiet) as bar:
            for k, T_r1_from_board in enumerate(poses):
                found = []
                for index, T_r1_from_cam in enumerate(
                    (truth.T_r1_from_left, truth.T_r1_from_right)
                ):
                    clean = renderer.render(T_r1_from_cam, [RenderItem("board", T_r1_from_board)])
                    rng = frame_rng(seed, FRAME_BASE + k, index)
                    image = add_noise(clean, scenario.noise, rng) if cal.noisy else quantize(clean)
                    found.append(
                        detect_markers(
                            cv2, image, cal.rows, cal.cols, radius_m / cal.spacing, max_h_px
                        )
                    )
                left, right = found
                if left is None or right is None:
                    log.info("view %d: markers not found in both images; skipped", k)
                else:
                    views.append(k)
                    pixels[0].append(left)
                    pixels[1].append(right)
                bar.update(1)
    finally:
        renderer.release()
    if len(views) < MIN_VIEWS:
        raise CaptureKitError(
            f"calibrate: markers found by both cameras in only {len(views)} of {len(poses)}"
            f" views (need {MIN_VIEWS}); check the calibration.* and render.* settings"
        )

    points_r1 = np.concatenate([pts_board @ poses[k][:3, :3].T + poses[k][:3, 3] for k in views])
    planar_rms, fixture_rms, Ks, T_r1, corrected, dists = [], [], [], [], [], []
    for side, px in zip(("left", "right"), pixels, strict=True):
        rms0, K0, px_corr, d0 = _calibrate_planar(cv2, px, size, pts_board, radius_m, distorted)
        rms1, K, T, d = _fit_to_fixture(
            cv2, K0, points_r1, np.concatenate(px_corr), size, d0 if distorted else None
        )
        if rms1 > MAX_FIXTURE_RMS_PX:
            raise CaptureKitError(
                f"calibrate: {side} camera: the markers do not fit the fixture's board poses"
                f" (RMS {rms1:.3f} px > {MAX_FIXTURE_RMS_PX} px)"
            )
        planar_rms.append(rms0)
        fixture_rms.append(rms1)
        Ks.append(K)
        T_r1.append(T)
        corrected.append(px_corr)
        dists.append(d if distorted else np.zeros(5))
    obj = [pts_board.astype(np.float32)] * len(views)
    stereo_rms, *_, R_cv, T_cv, _, _ = cv2.stereoCalibrate(
        obj,
        [p.astype(np.float32) for p in corrected[0]],
        [p.astype(np.float32) for p in corrected[1]],
        Ks[0],
        dists[0],
        Ks[1],
        dists[1],
        size,
        flags=cv2.CALIB_FIX_INTRINSIC,
        criteria=_criteria(cv2),
    )
    R: FloatArray = np.asarray(R_cv, dtype=np.float64)
    T_lr: FloatArray = np.asarray(T_cv, dtype=np.float64).ravel()
    calib = StereoCalibration.from_parts(
        Ks[0],
        Ks[1],
        T_r1[0],
        T_r1[1],
        (fixture_rms[0], fixture_rms[1], float(stereo_rms)),
        dist_left=dists[0],
        dist_right=dists[1],
    )
    errors = calibration_errors(scenario, calib, R, T_lr)
    extra = {
        "scenario": scenario.scenario.name,
        "scenario_sha256": scenario.digest(),
        "seed": seed,
        "image_size_px": list(size),
        "noisy": cal.noisy,
        "views": {"requested": len(poses), "used": len(views), "indices": views},
        "true": {"C_L": truth.C_left.tolist(), "C_R": truth.C_right.tolist()},
        "extrinsics": {
            "stereo": {
                "R_right_from_left": R.tolist(),
                "T_right_from_left_m": T_lr.tolist(),
                "baseline_m": float(np.linalg.norm(T_lr)),
            }
        },
        "reprojection": {"left_planar_rms_px": planar_rms[0], "right_planar_rms_px": planar_rms[1]},
        "errors": errors,
    }
    write_calibration(run_dir / CALIBRATION_JSON, calib, extra)
    wall = time.perf_counter() - t_start
    log.info(
        "calibrated from %d views: RMS %.3f / %.3f px, stereo %.3f px",
        len(views),
        calib.left_rms_px,
        calib.right_rms_px,
        calib.stereo_rms_px,
    )
    record_stage(
        run_dir,
        "calibrate",
        scenario,
        wall_time_s=wall,
        artifacts=[CALIBRATION_JSON],
        extra={
            "views_used": len(views),
            "left_rms_px": round(calib.left_rms_px, 4),
            "right_rms_px": round(calib.right_rms_px, 4),
            "stereo_rms_px": round(calib.stereo_rms_px, 4),
        },
    )
    return CalibrateResult(run_dir, calib, len(views), wall, errors)
