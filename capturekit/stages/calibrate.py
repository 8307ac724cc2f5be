"""Stage ``calibrate``: emulated calibration of the base stereo pair (Section 4.2.5).

Renders the circular marker board at ``calibration.views`` known poses in Σ_R1 for both
base cameras (the render layer), hands the noisy images to ``vision.calibration`` (marker
detection, the OpenCV fits, the errors against the true model) and writes
``calibration.json`` with C_L, C_R in the paper's normalized form (Eqs. 7–8).
docs/calibration.md has the method and the figures.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from capturekit.core.camera.calibration import (
    StereoCalibration,
    board_poses,
    marker_points_board,
    true_calibration,
)
from capturekit.core.camera.noise import add_noise, frame_rng, quantize
from capturekit.core.camera.pinhole import PinholeCamera
from capturekit.core.config.scenario import Scenario
from capturekit.core.spatial.frames import FloatArray
from capturekit.errors import CaptureKitError
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.calibration import write_calibration
from capturekit.stages._common import progress, record_stage, refuse_imported, staging

if TYPE_CHECKING:
    from capturekit.render.renderer import Renderer

log = logging.getLogger(__name__)

CALIBRATION_JSON = catalog.CALIBRATION_JSON.path
POSE_STREAM = 0xCA1B
"""Entropy word of the board-pose random stream: SeedSequence([seed, POSE_STREAM])."""
FRAME_BASE = 1 << 30
"""View k's image noise is frame_rng(seed, FRAME_BASE + k, camera): clear of the frame
indices of the mission's images, so no calibration image shares a noise field with one."""
MIN_VIEWS = 6
"""Fewest views seen by both cameras accepted for a calibration."""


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


def _noisy_view(
    renderer: Renderer,
    scenario: Scenario,
    view: int,
    camera: int,
    T_r1_from_camera: FloatArray,
    T_r1_from_board: FloatArray,
) -> np.ndarray:
    """One camera's image of the board: rendered, then the mission's noise model (its own
    stream per view and camera) or quantization alone."""
    from capturekit.render.renderer import RenderItem

    clean = renderer.render(T_r1_from_camera, [RenderItem("board", T_r1_from_board)])
    if not scenario.calibration.noisy:
        return quantize(clean)
    return add_noise(clean, scenario.noise, frame_rng(scenario.seed, FRAME_BASE + view, camera))


def _detect_views(
    scenario: Scenario, poses: list[FloatArray], quiet: bool
) -> tuple[list[int], tuple[list[FloatArray], list[FloatArray]]]:
    """Render each board pose for both cameras (where the model mounts them), add the
    images' noise and find the markers: the views found in both images, and their pixels."""
    from capturekit.render.renderer import Renderer
    from capturekit.vision import calibration as vcal

    cal, truth = scenario.calibration, true_calibration(scenario)
    radius_over_spacing = 0.5 * cal.diameter / cal.spacing
    max_h_px = (
        vcal.MAX_HOMOGRAPHY_RESIDUAL_DISTORTED_PX
        if scenario.cameras.distorted
        else vcal.MAX_HOMOGRAPHY_RESIDUAL_PX
    )
    views: list[int] = []
    pixels: tuple[list[FloatArray], list[FloatArray]] = ([], [])
    renderer = Renderer(scenario, PinholeCamera.from_config(scenario.cameras))
    try:
        renderer.add_calibration_board(cal.rows, cal.cols, cal.spacing, cal.diameter, cal.margin)
        with progress(len(poses), "calibrate", "view", quiet) as bar:
            for k, T_r1_from_board in enumerate(poses):
                found = [
                    vcal.detect_markers(
                        _noisy_view(renderer, scenario, k, index, T_r1_from_cam, T_r1_from_board),
                        cal.rows,
                        cal.cols,
                        radius_over_spacing,
                        max_h_px,
                    )
                    for index, T_r1_from_cam in enumerate(
                        (truth.T_r1_from_left, truth.T_r1_from_right)
                    )
                ]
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
    return views, pixels


def calibrate(config: CalibrateConfig) -> CalibrateResult:
    """Calibrate the base stereo pair from rendered marker images; write calibration.json."""
    from capturekit.vision.calibration import calibration_errors, fit_stereo

    scenario, run_dir = config.scenario, ensure_run_folder(config.run_dir)
    refuse_imported(run_dir, "calibrate")  # a recording's folder: nothing to calibrate over it
    t_start = time.perf_counter()
    cal, seed = scenario.calibration, scenario.seed
    camera = PinholeCamera.from_config(scenario.cameras)
    size = (camera.width_px, camera.height_px)
    try:
        poses = board_poses(
            scenario, np.random.default_rng(np.random.SeedSequence([seed, POSE_STREAM]))
        )
    except ValueError as exc:
        raise CaptureKitError(str(exc)) from None
    views, pixels = _detect_views(scenario, poses, config.quiet)
    if len(views) < MIN_VIEWS:
        raise CaptureKitError(
            f"calibrate: markers found by both cameras in only {len(views)} of {len(poses)}"
            f" views (need {MIN_VIEWS}); check the calibration.* and render.* settings"
        )
    fit = fit_stereo(
        pixels,
        [poses[k] for k in views],
        marker_points_board(cal),
        0.5 * cal.diameter,
        size,
        scenario.cameras.distorted,
    )
    calib, R, T_lr = fit.calibration, fit.R_right_from_left, fit.T_right_from_left_m
    errors = calibration_errors(scenario, calib, R, T_lr)
    truth = true_calibration(scenario)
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
        "reprojection": {
            "left_planar_rms_px": fit.planar_rms_px[0],
            "right_planar_rms_px": fit.planar_rms_px[1],
        },
        "errors": errors,
    }
    wall = time.perf_counter() - t_start
    log.info(
        "calibrated from %d views: RMS %.3f / %.3f px, stereo %.3f px",
        len(views),
        calib.left_rms_px,
        calib.right_rms_px,
        calib.stereo_rms_px,
    )
    with staging(run_dir, "calibrate") as staged:
        write_calibration(staged.path(CALIBRATION_JSON), calib, extra)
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
            staged=staged,
        )
    return CalibrateResult(run_dir, calib, len(views), wall, errors)
