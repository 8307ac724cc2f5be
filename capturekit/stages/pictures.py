"""Stage ``pictures``: the paper's image-processing steps on one frame (Figs. 8–12).

Reads ``images.bag``, ``frames.parquet`` and ``calibration.json``, runs the steps on the
chosen image (``capturekit.vision.step_trace``) and has ``capturekit.report.step_figures``
draw them into ``figures/steps_*.png`` (the camera image, the median-filtered image, the
Canny edges, the Hough lines, the recognised support, P1–P6 and an overview).

The steps and their parameters are those of ``PaperAlgorithm``; for a frame after the
first, ``PaperAlgorithm`` is run over the earlier frames so that the reference points are
the ones it tracks to that frame.

If the support is not recognised, the noisy, filtered, edges, lines and overview pictures
are still written (the overview says why recognition failed), stale support and features
pictures are removed, the stage is recorded with status ``not_recognised``, and
``SupportNotRecognisedError`` is raised: a one-line error from the CLI, with the written
paths in its ``result`` for notebooks.
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from capturekit.core.config.scenario import Acquisition, Scenario
from capturekit.core.mission.scene import scene_state_from_columns
from capturekit.core.spatial.frames import FloatArray
from capturekit.errors import ArtifactError, CaptureKitError, ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.calibration import read_calibration
from capturekit.io.images import write_png
from capturekit.io.parquet import read_table
from capturekit.io.rosbag import StereoFrame, read_stereo_frames
from capturekit.io.verify import guarded
from capturekit.report.step_figures import EXACT_PICTURES, picture_path, write_step_pictures
from capturekit.stages._common import check_inputs, record_stage, staging
from capturekit.vision.context import vision_context

if TYPE_CHECKING:
    from collections.abc import Generator

    from capturekit.vision.interface import Algorithm

log = logging.getLogger(__name__)

FIGURES_DIR = catalog.FIGURES_DIR.path
FRAMES_SCHEMA = catalog.FRAMES_PARQUET.schema_id
SIDES = ("left", "right")


@dataclass(frozen=True)
class StepPicturesConfig:
    """Inputs of ``step_pictures``."""

    scenario: Scenario
    run_dir: Path
    frame: int = 0
    side: str = "left"


@dataclass(frozen=True)
class StepPicturesResult:
    run_dir: Path
    frame: int
    side: str
    paths: tuple[Path, ...]  # the PNGs written, in step_figures.PICTURES order
    hough_lines: int  # clustered Hough lines
    pr1: FloatArray  # the reference points recognition started from (tracked to the frame)
    pr2: FloatArray
    corners_uv: FloatArray | None  # P1–P6 (6, 2); None when not recognised
    detail: str  # why recognition failed; empty when it did not
    wall_time_s: float

    @property
    def recognised(self) -> bool:
        return self.corners_uv is not None


class SupportNotRecognisedError(CaptureKitError):
    """The support was not recognised on the chosen frame; the pictures up to the Hough
    lines (and the overview) were written, see ``result``."""

    def __init__(self, message: str, result: StepPicturesResult):
        super().__init__(message)
        self.result = result


def _track_to(bag: Path, stamps: np.ndarray, index: int, algorithm: Algorithm) -> StereoFrame:
    """Stereo pair ``index`` of the bag, after the algorithm has measured the earlier ones
    (streamed: a late frame does not hold the run in memory)."""
    seen = 0
    # A generator: closing it shuts the bag reader now, not when it is collected.
    gen = cast("Generator[StereoFrame, None, None]", read_stereo_frames(bag))
    with contextlib.closing(gen) as pairs:
        for fr in guarded(pairs, bag, "images bag"):
            seen += 1
            if int(stamps[fr.index]) != fr.stamp_ns:
                raise ArtifactError(
                    f"{bag}: frame {fr.index} (stamp {fr.stamp_ns} ns) "
                    "does not match frames.parquet"
                )
            if fr.index == index:
                return fr
            algorithm.measure(fr.left, fr.right)
    raise ArtifactError(f"{bag}: {seen} stereo pairs, frames.parquet lists {stamps.size}")


def _pair_and_refs(
    sc: Scenario, run_dir: Path, index: int, side: str
) -> tuple[StereoFrame, FloatArray, FloatArray]:
    """Stereo pair ``index`` and the ``side`` image's Pr1, Pr2 as ``PaperAlgorithm`` has
    tracked them to it over the earlier frames."""
    from capturekit.vision.algorithms import PaperAlgorithm

    frames, _ = read_table(catalog.FRAMES_PARQUET.under(run_dir), FRAMES_SCHEMA)
    n = int(frames["frame"].size)
    if not 0 <= index < n:
        raise ScenarioError(f"--frame {index}: out of range (0..{n - 1})")
    calibration = read_calibration(catalog.CALIBRATION_JSON.under(run_dir))
    # The pictures show the paper's steps from the operator's reference points (Fig. 10).
    operator = replace(sc, vision=replace(sc.vision, acquisition=Acquisition.OPERATOR))
    algorithm = PaperAlgorithm(
        vision_context(operator, calibration, scene_state_from_columns(sc, frames, 0))
    )
    pair = _track_to(
        catalog.IMAGES_BAG.under(run_dir), np.asarray(frames["stamp_ns"]), index, algorithm
    )
    refs = algorithm.refs[side]
    assert refs is not None  # operator's acquisition
    pr1, pr2 = (np.asarray(p, float) for p in refs)
    return pair, pr1, pr2


def step_pictures(config: StepPicturesConfig) -> StepPicturesResult:
    """Pictures of the paper's steps on one frame of a run, into ``run_dir/figures``."""
    from capturekit.vision.algorithms import PaperAlgorithm
    from capturekit.vision.step_trace import trace_steps

    t0 = time.perf_counter()
    sc, side, index = config.scenario, config.side, config.frame
    if side not in SIDES:
        raise ScenarioError(f"--side {side}: expected left or right")
    run_dir = ensure_run_folder(config.run_dir)
    check_inputs(
        run_dir,
        "pictures",
        (catalog.IMAGES_BAG.path, catalog.FRAMES_PARQUET.path, catalog.CALIBRATION_JSON.path),
    )
    pair, pr1, pr2 = _pair_and_refs(sc, run_dir, index, side)
    image = pair.left if side == "left" else pair.right
    trace = trace_steps(image, pr1, pr2, PaperAlgorithm.HOUGH)
    figures = run_dir / FIGURES_DIR
    heading = (
        f"The steps of Xu et al. 2010, Figs. 8–12: {sc.scenario.name}, frame {index} "
        f"(t = {pair.time_s:.2f} s), {side} camera"
    )
    # The pictures are drawn into a staged figures folder that replaces the run's whole
    # with the manifest entry (no stale support or features picture of an earlier frame).
    with staging(run_dir, "pictures") as staged:
        staged_figures = staged.path(FIGURES_DIR)
        staged_figures.mkdir()
        exact = {"noisy": trace.noisy, "filtered": trace.filtered, "edges": trace.edges}
        for name in EXACT_PICTURES:
            write_png(picture_path(staged_figures, name), exact[name])
        drawn = write_step_pictures(trace, staged_figures, side, heading)
        staged_paths = (*(picture_path(staged_figures, n) for n in EXACT_PICTURES), *drawn)
        written = tuple(figures / p.name for p in staged_paths)
        wall = time.perf_counter() - t0
        record_stage(
            run_dir,
            "pictures",
            sc,
            wall_time_s=wall,
            artifacts=[FIGURES_DIR],
            extra={
                "frame": index,
                "side": side,
                "status": "ok" if trace.recognised else "not_recognised",
                "detail": trace.detail,
                "hough_lines": len(trace.lines),
            },
            staged=staged,
        )
    result = StepPicturesResult(
        run_dir,
        index,
        side,
        written,
        len(trace.lines),
        pr1,
        pr2,
        trace.corners_uv,
        trace.detail,
        wall,
    )
    if not trace.recognised:
        raise SupportNotRecognisedError(
            f"frame {index}, {side} image: support not recognised ({trace.detail}); the "
            f"pictures up to the Hough lines are in {figures}",
            result,
        )
    log.info("wrote %d step pictures of frame %d (%s) to %s", len(written), index, side, figures)
    return result
