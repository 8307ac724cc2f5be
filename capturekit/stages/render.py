"""Stage ``render``: the base stereo pair's noisy images at the vision rate, from the truth."""

from __future__ import annotations

import logging
import os
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from capturekit.core.camera.pinhole import PinholeCamera
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import SceneState, T_r1_from_camera
from capturekit.core.mission.tf_tree import camera_frame_id, tf_tree
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.mission.vision_frames import frame_columns, scene_at, vision_rows
from capturekit.core.spatial.frames import FloatArray
from capturekit.errors import ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder, fault_point
from capturekit.io.images import write_png
from capturekit.io.parquet import read_truth, write_table
from capturekit.io.ros_messages import camera_info_message, image_message
from capturekit.io.rosbag import (
    STEREO_TOPICS,
    add_frames_topics,
    add_stereo_topics,
    open_bag,
    write_frames_tf,
)
from capturekit.io.urdf import robot_descriptions
from capturekit.render.process import start_render_process
from capturekit.render.worker import (
    PairResult,
    init_worker,
    render_pair,
    worker_ready,
)
from capturekit.stages._common import Staging, check_inputs, progress, record_stage, staging

log = logging.getLogger(__name__)

IMAGES_BAG = catalog.IMAGES_BAG.path
FRAMES_PARQUET = catalog.FRAMES_PARQUET.path
FRAMES_SCHEMA = catalog.FRAMES_PARQUET.schema_id
PNG_DIR = catalog.PNG_DIR.path


@dataclass(frozen=True)
class RenderImagesConfig:
    """Inputs of ``render_images``."""

    scenario: Scenario
    run_dir: Path
    quiet: bool = False
    png_frames: tuple[int, ...] = ()
    workers: int = 0  # 0: one per CPU core


@dataclass(frozen=True)
class RenderImagesResult:
    run_dir: Path
    frames: int
    wall_time_s: float

    @property
    def pairs_per_s(self) -> float:
        return self.frames / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def _pairs(
    scenario: Scenario, states: list[SceneState], keep: set[int], workers: int
) -> Iterator[PairResult]:
    """Rendered pairs in frame order; a bounded window of work in flight keeps memory flat.
    With several processes, this one renders the first pairs itself while they start (a
    spawned process takes about a second to import and make its context), and does not
    wait for them to exit."""
    if workers <= 1:
        init_worker(scenario)
        for i, st in enumerate(states):
            yield render_pair(i, st, i in keep)
        return
    pool = ProcessPoolExecutor(
        workers,
        mp_context=get_context("spawn"),
        initializer=start_render_process,
        initargs=(os.getpid(), scenario),
    )
    try:
        started = [pool.submit(worker_ready) for _ in range(workers)]  # starts them all
        it = iter(enumerate(states))
        if not all(f.done() for f in started):
            init_worker(scenario)
            for i, st in it:
                yield render_pair(i, st, i in keep)
                if all(f.done() for f in started):
                    break
        window: deque[Future[PairResult]] = deque()
        for i, st in it:
            window.append(pool.submit(render_pair, i, st, i in keep))
            if len(window) >= 2 * workers:
                yield window.popleft().result()
        while window:
            yield window.popleft().result()
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def _stereo_projections(sc: Scenario, K: FloatArray) -> dict[str, FloatArray]:
    """camera_info's P of the rectified pair (the right camera's carries -f·baseline)."""
    baseline = float(
        np.linalg.norm(
            T_r1_from_camera(sc, "base_right")[:3, 3] - T_r1_from_camera(sc, "base_left")[:3, 3]
        )
    )
    return {
        "left": np.hstack([K, np.zeros((3, 1))]),
        "right": np.hstack([K, np.array([[-K[0, 0] * baseline], [0.0], [0.0]])]),
    }


@dataclass(frozen=True)
class _Frames:
    """What render draws: the truth rows at the vision rate, their scenes and stamps, the
    camera and its rectified projections, the PNG frames and the render processes."""

    truth: TruthTrajectory
    rows: np.ndarray
    states: list[SceneState]
    stamps: np.ndarray
    cam: PinholeCamera
    P: dict[str, FloatArray]
    keep: set[int]
    workers: int


def render_images(config: RenderImagesConfig) -> RenderImagesResult:
    """Render the base stereo pair at the vision rate: images.bag, frames.parquet, PNGs."""
    sc, run_dir = config.scenario, ensure_run_folder(config.run_dir)
    check_inputs(run_dir, "render", (catalog.TRUTH_PARQUET.path,))
    truth, meta = read_truth(catalog.TRUTH_PARQUET.under(run_dir))
    if meta.get("scenario_sha256") not in (None, sc.digest()):
        log.warning(
            "truth.parquet was simulated from another scenario than the one given; "
            "rendering with the given one"
        )
    rows = vision_rows(sc, truth)
    bad = [k for k in config.png_frames if not 0 <= k < rows.size]
    if bad:
        raise ScenarioError(f"--png: frame {bad[0]} out of range (0..{rows.size - 1})")
    cam = PinholeCamera.from_config(sc.cameras)
    frames = _Frames(
        truth,
        rows,
        [scene_at(sc, truth, int(r)) for r in rows],
        np.round(truth.time_s[rows] * 1e9).astype(np.int64),
        cam,
        _stereo_projections(sc, cam.K),
        set(config.png_frames),
        config.workers or (os.cpu_count() or 1),
    )
    t0 = time.perf_counter()
    with staging(run_dir, "render") as staged:
        return _render(config, frames, t0, staged)


def _render(
    config: RenderImagesConfig, frames: _Frames, t0: float, staged: Staging
) -> RenderImagesResult:
    """The work of ``render_images`` once its inputs are checked; outputs to ``staged``."""
    sc, run_dir = config.scenario, config.run_dir
    truth, rows, stamps, keep, workers = (
        frames.truth,
        frames.rows,
        frames.stamps,
        frames.keep,
        frames.workers,
    )
    _write_images_bag(config, frames, staged)
    wall = time.perf_counter() - t0
    columns = {k: v[rows] for k, v in truth.to_columns().items()}
    columns.update(frame=np.arange(rows.size), stamp_ns=stamps, time=truth.time_s[rows])
    write_table(
        staged.path(FRAMES_PARQUET),
        columns,
        frame_columns(),
        FRAMES_SCHEMA,
        {
            "scenario": sc.scenario.name,
            "scenario_sha256": sc.digest(),
            "seed": sc.seed,
            "vision_rate_hz": sc.vision.rate_hz,
            "epoch_utc": sc.simulation.epoch_utc,
        },
    )
    artifacts = [IMAGES_BAG, FRAMES_PARQUET]
    artifacts += [
        f"{PNG_DIR}/frame{k:05d}_left_{kind}.png"
        for k in sorted(keep)
        for kind in ("clean", "noisy")
    ]
    record_stage(
        run_dir,
        "render",
        sc,
        wall_time_s=wall,
        artifacts=artifacts,
        extra={"frames": int(rows.size), "workers": workers},
        staged=staged,
    )
    log.info(
        "rendered %d stereo pairs in %.1f s (%.1f pairs/s, %d workers)",
        rows.size,
        wall,
        rows.size / wall,
        workers,
    )
    return RenderImagesResult(run_dir, int(rows.size), wall)


def _write_images_bag(config: RenderImagesConfig, frames: _Frames, staged: Staging) -> None:
    """images.bag (the stereo pairs, their camera_info and the TF tree) and the PNGs of
    ``frames.keep``, rendered by ``frames.workers`` processes, into ``staged``."""
    sc, cam, P, stamps, states = config.scenario, frames.cam, frames.P, frames.stamps, frames.states
    truth, rows, keep, workers, K = frames.truth, frames.rows, frames.keep, frames.workers, cam.K
    # The TF tree at each image, so that the images bag alone shows the scene.
    tf_dynamic, tf_static = tf_tree(
        sc, TruthTrajectory.from_columns({k: v[rows] for k, v in truth.to_columns().items()})
    )
    with (
        open_bag(staged.path(IMAGES_BAG), sc.simulation.epoch_ns) as bag,
        progress(len(states), "render", "pair", config.quiet) as bar,
    ):
        add_stereo_topics(bag)
        add_frames_topics(
            bag, bag.stamp(int(stamps[0]) if stamps.size else 0), tf_static, robot_descriptions(sc)
        )
        for index, noisy, clean in _pairs(sc, states, keep, workers):
            ns = bag.stamp(int(stamps[index]))
            write_frames_tf(bag, ns, tf_dynamic, index)
            for side, img in zip(("left", "right"), noisy, strict=True):
                image_topic, info_topic = STEREO_TOPICS[side]
                frame_id = camera_frame_id(f"base_{side}")
                bag.write(image_topic, ns, image_message(ns, frame_id, img))
                bag.write(
                    info_topic,
                    ns,
                    camera_info_message(ns, frame_id, cam.width_px, cam.height_px, K, P[side]),
                )
            if index in keep and clean[0] is not None:
                stem = f"{PNG_DIR}/frame{index:05d}_left"
                write_png(staged.path(f"{stem}_clean.png"), clean[0])
                write_png(staged.path(f"{stem}_noisy.png"), noisy[0])
            bar.update(1)
            fault_point("render", "working")  # tests: killed while the workers render
