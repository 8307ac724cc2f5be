"""Stage ``render``: the base stereo pair's noisy images at the vision rate, from the truth."""

from __future__ import annotations

import logging
import os
import time
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import overload

import numpy as np

from capturekit.core.camera.pinhole import PinholeCamera
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import SceneState, T_r1_from_camera
from capturekit.core.mission.tf_tree import camera_frame_id, tf_tree
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.mission.vision_frames import (
    check_vision_times,
    frame_columns,
    scene_at,
    vision_step,
)
from capturekit.core.spatial.frames import FloatArray
from capturekit.errors import ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder, fault_point
from capturekit.io.images import write_png
from capturekit.io.parquet import read_truth_every, write_table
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
from capturekit.stages._common import (
    Staging,
    check_inputs,
    progress,
    record_stage,
    refuse_imported,
    staging,
)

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
    scenario: Scenario, states: Sequence[SceneState], keep: set[int], workers: int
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

    truth: TruthTrajectory  # the truth's rows at the vision instants, one per frame
    rows: np.ndarray  # 0 … frames − 1
    states: Sequence[SceneState]
    stamps: np.ndarray
    cam: PinholeCamera
    P: dict[str, FloatArray]
    keep: set[int]
    workers: int


class _Scenes(Sequence[SceneState]):
    """The scene at each vision row, made when the renderer asks for it: memory does not
    grow with the number of frames."""

    def __init__(self, scenario: Scenario, truth: TruthTrajectory) -> None:
        self._scenario, self._truth = scenario, truth

    def __len__(self) -> int:
        return self._truth.n_rows

    @overload
    def __getitem__(self, i: int) -> SceneState: ...

    @overload
    def __getitem__(self, i: slice) -> list[SceneState]: ...

    def __getitem__(self, i: int | slice) -> SceneState | list[SceneState]:
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        return scene_at(self._scenario, self._truth, i % len(self))


def render_images(config: RenderImagesConfig) -> RenderImagesResult:
    """Render the base stereo pair at the vision rate: images.bag, frames.parquet, PNGs."""
    sc, run_dir = config.scenario, ensure_run_folder(config.run_dir)
    refuse_imported(run_dir, "render")  # a recording's folder: nothing to render over it
    check_inputs(run_dir, "render", (catalog.TRUTH_PARQUET.path,))
    # Only the vision rows of the truth, read a row group at a time (``read_truth_every``):
    # render's memory does not grow with the mission's length at the control rate.
    truth, meta, _ = read_truth_every(catalog.TRUTH_PARQUET.under(run_dir), vision_step(sc))
    check_vision_times(sc, truth.time_s)
    if meta.get("scenario_sha256") not in (None, sc.digest()):
        log.warning(
            "truth.parquet was simulated from another scenario than the one given; "
            "rendering with the given one"
        )
    rows = np.arange(truth.n_rows)  # the frames: every row read is a vision instant
    bad = [k for k in config.png_frames if not 0 <= k < rows.size]
    if bad:
        raise ScenarioError(f"--png: frame {bad[0]} out of range (0..{rows.size - 1})")
    cam = PinholeCamera.from_config(sc.cameras)
    frames = _Frames(
        truth,
        rows,
        _Scenes(sc, truth),
        np.round(truth.time_s * 1e9).astype(np.int64),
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
    columns: dict[str, np.ndarray] = dict(truth.to_columns())  # each row a frame: no copy
    columns.update(frame=np.arange(rows.size), stamp_ns=stamps, time=truth.time_s)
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
    truth, keep, workers, K = frames.truth, frames.keep, frames.workers, cam.K
    # The TF tree at each image (every row of frames.truth), so that the images bag alone
    # shows the scene.
    tf_dynamic, tf_static = tf_tree(sc, truth)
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
