"""Vision in the loop across processes: rendering and measuring overlap with the dynamics.

``VisionPipeline`` (``stages.sensors.VisionSource`` with rendering processes) runs each
sample of the loop through two kinds of process while the simulation goes on:

- **render workers** (``closed_loop.render_workers``): each renders a pair (the same
  ``render.worker.render_pair`` as ``capturekit render``) and writes it into a ring of
  image slots in shared memory (a file in ``/dev/shm``, mapped by every process), so that
  no image goes through a pipe;
- **one measuring process**: undistorts and measures the pairs in image order (the
  algorithms track from frame to frame), with the offline stage's context.

The loop's process only builds the samples and collects the small results when their
latency has passed. A pair is handed to the measuring process as soon as it and every
earlier pair are rendered (the render pool's done-callbacks keep the order); a slot is
reused only once its frame's result is in, which the latency bounds to a few frames.
The results are those of measuring in the loop's process, bit for bit: the same images,
measured in the same order by the same code.
"""

from __future__ import annotations

import math
import os
import tempfile
import threading
import time
from concurrent.futures import Future, InvalidStateError, ProcessPoolExecutor
from dataclasses import dataclass
from functools import partial
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import SceneState, scene_state
from capturekit.core.spatial.frames import FloatArray, quat_wxyz_from_rotation
from capturekit.errors import CaptureKitError
from capturekit.sim.sensors import VisionSample

# Where an out-of-view target is put for rendering: far outside every frustum.
AWAY_XYZ = np.array([1.0e4, 1.0e4, 1.0e4])

Measured = tuple[str, FloatArray | None, FloatArray | None, float]
"""A measurement: status, T_r1_from_r2 and T_r1_from_cap (None unless ok), its time in ms."""


def in_outage(scenario: Scenario, time_s: float) -> bool:
    return any(o.start_s <= time_s < o.end_s for o in scenario.vision.outages)


def scene_at(scenario: Scenario, s: VisionSample, rendered: bool = True) -> SceneState:
    """The scene at a sample; ``rendered``: as imaged (the target away in an outage), else
    as the chaser knows it (the truth, for the context and per-frame knowledge)."""
    q_c, q_t = s.chaser_q, s.target_q
    base_quat = quat_wxyz_from_rotation(Rotation.from_rotvec(q_c[:3]))
    target_quat = quat_wxyz_from_rotation(Rotation.from_rotvec(q_t[:3]))
    away = rendered and in_outage(scenario, s.time_s)
    target_xyz = AWAY_XYZ if away else q_t[3:6]
    return scene_state(scenario, q_c[3:6], base_quat, q_c[6:12], target_xyz, target_quat)


@dataclass(frozen=True)
class ImageRing:
    """Slots of stereo pairs (uint8, slot × camera × row × column) in a shared file."""

    path: str
    slots: int
    height: int
    width: int

    @staticmethod
    def create(slots: int, height: int, width: int) -> ImageRing:
        folder = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()
        fd, path = tempfile.mkstemp(prefix="capturekit-images-", dir=folder)
        os.close(fd)
        ring = ImageRing(path, slots, height, width)
        ring.open("w+")  # sizes the file
        return ring

    def open(self, mode: Literal["r", "r+", "w+"]) -> np.memmap:
        shape = (self.slots, 2, self.height, self.width)
        return np.memmap(self.path, dtype=np.uint8, mode=mode, shape=shape)

    def remove(self) -> None:
        Path(self.path).unlink(missing_ok=True)


# ---- the render workers ----------------------------------------------------------------

_RENDER: dict[str, Any] = {}


def init_render_worker(scenario: Scenario, ring: ImageRing) -> None:
    from capturekit.render.worker import init_worker

    init_worker(scenario, pooled=True)
    _RENDER["scenario"] = scenario
    _RENDER["ring"] = ring.open("r+")


def render_into_ring(s: VisionSample, slot: int) -> None:
    """Render sample ``s``'s noisy pair into ``slot`` of the ring."""
    from capturekit.render.worker import render_pair

    scenario, buf = _RENDER["scenario"], _RENDER["ring"]
    _, noisy, _ = render_pair(s.frame, scene_at(scenario, s), False)
    for cam, img in enumerate(noisy):
        if img.dtype != np.uint8 or img.shape != buf.shape[2:]:
            raise CaptureKitError(
                f"render_pair: expected {buf.shape[2:]} uint8 images, got {img.shape} {img.dtype}"
            )
        buf[slot, cam] = img


# ---- the measuring process -------------------------------------------------------------

_MEASURE: dict[str, Any] = {}


def init_measurer(
    scenario: Scenario, calibration: StereoCalibration, algorithm: str, ring: ImageRing
) -> None:
    from capturekit.vision.algorithms import get_algorithm
    from capturekit.vision.context import undistorter

    _MEASURE.update(
        scenario=scenario,
        calibration=calibration,
        factory=get_algorithm(algorithm),
        undistort=undistorter(scenario, calibration),
        ring=ring.open("r"),
        algorithm=None,
    )


def measure_pair(
    state: dict[str, Any], s: VisionSample, left: np.ndarray, right: np.ndarray
) -> Measured:
    """Undistort and measure one pair with the algorithm in ``state`` (made at the first
    pair, with the operator's reference points and the lighting of its scene, as the
    offline stage does)."""
    from capturekit.vision.context import frame_info, vision_context

    sc = state["scenario"]
    known = scene_at(sc, s, rendered=False)
    if state["algorithm"] is None:
        state["algorithm"] = state["factory"](vision_context(sc, state["calibration"], known))
    left, right = state["undistort"].pair(left, right)
    t0 = time.perf_counter()
    m = state["algorithm"].measure(left, right, frame_info(sc, known))
    ms = (time.perf_counter() - t0) * 1e3
    if not m.ok:
        return m.status.value, None, None, ms
    return "ok", m.T_r1_from_r2, m.T_r1_from_cap, ms


def measure_from_ring(s: VisionSample, slot: int) -> Measured:
    buf = _MEASURE["ring"]
    return measure_pair(_MEASURE, s, np.array(buf[slot, 0]), np.array(buf[slot, 1]))


# ---- the loop's side -------------------------------------------------------------------


def _ready() -> None:
    """A task that only makes its pool start a process."""


def _chain(proxy: Future[Measured], done: Future[Measured]) -> None:
    """Hand a finished measurement on to the future the loop waits for (unless the loop
    has cancelled it, closing)."""
    try:
        if done.cancelled():
            proxy.cancel()
        elif (exc := done.exception()) is not None:
            proxy.set_exception(exc)
        else:
            proxy.set_result(done.result())
    except InvalidStateError:
        pass


class VisionPipeline:
    """Render workers and the measuring process of the module doc."""

    def __init__(
        self, scenario: Scenario, calibration: StereoCalibration, algorithm: str, workers: int
    ):
        cams, vis = scenario.cameras, scenario.vision
        # Frames in flight: those within the latency, the one sampled at the instant the
        # oldest is collected, and a margin; twice that many slots.
        in_flight = math.ceil(vis.latency_s * vis.rate_hz - 1e-9) + 2
        self.ring = ImageRing.create(2 * in_flight, cams.height_px, cams.width_px)
        self.workers = workers
        ctx = get_context("spawn")
        self._render = ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=init_render_worker, initargs=(scenario, self.ring)
        )
        self._measure = ProcessPoolExecutor(
            1,
            mp_context=ctx,
            initializer=init_measurer,
            initargs=(scenario, calibration, algorithm, self.ring),
        )
        self._lock = threading.Lock()
        self._samples: dict[int, VisionSample] = {}
        self._rendered: dict[int, Future[None]] = {}
        self._results: dict[int, Future[Measured]] = {}
        self._next_to_measure = 0
        # Start every process now (the pools start them on demand), so that they import and
        # set up while the loop's process builds the rest.
        for _ in range(workers):
            self._render.submit(_ready)
        self._measure.submit(_ready)

    def submit(self, s: VisionSample) -> Future[Measured]:
        """Start sample ``s`` (frames in order from 0); the future of its measurement."""
        with self._lock:
            previous = self._results.pop(s.frame - self.ring.slots, None)
        if previous is not None:
            previous.result()  # its slot is free once it has been measured
        proxy: Future[Measured] = Future()
        with self._lock:
            self._samples[s.frame] = s
            self._results[s.frame] = proxy
        job = self._render.submit(render_into_ring, s, s.frame % self.ring.slots)
        job.add_done_callback(partial(self._on_rendered, s.frame))
        return proxy

    def _on_rendered(self, frame: int, job: Future[None]) -> None:
        """Hand the rendered pairs to the measuring process in image order."""
        with self._lock:
            self._rendered[frame] = job
            while self._next_to_measure in self._rendered:
                k = self._next_to_measure
                self._next_to_measure += 1
                done, s, proxy = self._rendered.pop(k), self._samples.pop(k), self._results[k]
                if done.cancelled() or proxy.cancelled():
                    proxy.cancel()
                elif (exc := done.exception()) is not None:
                    proxy.set_exception(exc)  # under the lock: the loop cancels only at close
                else:
                    try:
                        m = self._measure.submit(measure_from_ring, s, k % self.ring.slots)
                    except RuntimeError:  # shut down meanwhile: the loop is closing
                        proxy.cancel()
                        continue
                    m.add_done_callback(partial(_chain, proxy))

    def close(self) -> None:
        with self._lock:
            for proxy in self._results.values():
                proxy.cancel()
        self._render.shutdown(wait=True, cancel_futures=True)
        self._measure.shutdown(wait=True, cancel_futures=True)
        self.ring.remove()
