"""Vision in the loop across processes: rendering and measuring overlap with the dynamics.

``VisionPipeline`` (``stages.sensors.VisionSource`` with rendering processes) runs each
sample of the loop through two kinds of process while the simulation goes on:

- **render workers** (``closed_loop.render_workers``, the samples in turn): each renders a
  pair (the same ``render.worker.render_pair`` as ``capturekit render``) and writes it into
  a ring of image slots in shared memory, mapped by every process, so that no image goes
  through a pipe; it tells the measuring process which slot holds which frame;
- **one measuring process**: undistorts and measures the pairs in image order (the
  algorithms track from frame to frame), with the offline stage's context, as soon as a
  pair and every earlier one are rendered.

The loop's process only hands each sample on and collects its small result once the
latency has passed; it has no threads, so neither costs it a wait for the GIL. A slot is
reused only once its frame's result is in, which the latency bounds to a few frames. The
results are those of measuring in the loop's process, bit for bit: the same images,
measured in the same order by the same code.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing import get_context
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.camera.pixel_box import PixelBox
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import SceneState, scene_state
from capturekit.core.spatial.frames import FloatArray, quat_wxyz_from_rotation
from capturekit.errors import CaptureKitError
from capturekit.sim.sensors import VisionSample

# Where an out-of-view target is put for rendering: far outside every frustum.
AWAY_XYZ = np.array([1.0e4, 1.0e4, 1.0e4])

# status, T_r1_from_r2, T_r1_from_cap, the pose's 6×6 covariance (NaN: none), ms measuring,
# and with a far-range backup the source of the pose ("body" or "support"; "" without)
Measured = tuple[str, FloatArray | None, FloatArray | None, FloatArray | None, float, str]
"""A measurement: status, T_r1_from_r2 and T_r1_from_cap (None unless ok), its covariance,
its time in ms and its source."""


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
    """Slots of stereo pairs (uint8, slot × camera × row × column) in a block of shared
    memory. The block is Python's ``multiprocessing.shared_memory``: its resource tracker
    removes it even when the loop's process is killed."""

    name: str
    slots: int
    height: int
    width: int

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return (self.slots, 2, self.height, self.width)

    @staticmethod
    def create(slots: int, height: int, width: int) -> tuple[ImageRing, SharedMemory]:
        """The ring and its block (the creator closes and unlinks it)."""
        size = slots * 2 * height * width
        shm = SharedMemory(create=True, size=size)
        return ImageRing(shm.name, slots, height, width), shm

    def open(self) -> np.ndarray:
        """The slots as an array, in a process that uses the ring (its block stays mapped
        for the life of the process)."""
        shm = SharedMemory(name=self.name)
        _MAPPED.append(shm)
        return np.ndarray(self.shape, dtype=np.uint8, buffer=shm.buf)


_MAPPED: list[SharedMemory] = []  # the blocks this process maps


# ---- the render workers ----------------------------------------------------------------

_RENDER: dict[str, Any] = {}


def init_render_worker(scenario: Scenario, ring: ImageRing) -> None:
    from capturekit.render.worker import init_worker

    init_worker(scenario, pooled=True)
    _RENDER["scenario"] = scenario
    _RENDER["ring"] = ring.open()


def render_into_ring(s: VisionSample, slot: int) -> SceneState:
    """Render sample ``s``'s noisy pair into ``slot`` of the ring; the scene as the chaser
    knows it (the rendered one but in an outage), for the measuring process."""
    from capturekit.render.worker import render_pair

    scenario, buf = _RENDER["scenario"], _RENDER["ring"]
    state = scene_at(scenario, s)
    _, noisy, _ = render_pair(s.frame, state, False)
    for cam, img in enumerate(noisy):
        if img.dtype != np.uint8 or img.shape != buf.shape[2:]:
            raise CaptureKitError(
                f"render_pair: expected {buf.shape[2:]} uint8 images, got {img.shape} {img.dtype}"
            )
        buf[slot, cam] = img
    return scene_at(scenario, s, rendered=False) if in_outage(scenario, s.time_s) else state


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
        ring=ring.open(),
        algorithm=None,
    )


def _algorithm(state: dict[str, Any], known: SceneState) -> Any:
    """The algorithm in ``state``, made at the first pair with the operator's reference
    points and the lighting of its scene, as the offline stage does, and with the
    scenario's far-range backup (vision.backup_algorithm), if any: the bus's pose until
    the support is verified, then the support's (docs/closed-loop.md)."""
    if state["algorithm"] is None:
        from capturekit.vision.context import vision_context
        from capturekit.vision.features.contour_handover import with_backup

        sc, cal = state["scenario"], state["calibration"]
        state["algorithm"] = with_backup(sc, cal, state["factory"](vision_context(sc, cal, known)))
    return state["algorithm"]


def _measured(m: Any, ms: float, source: str) -> Measured:
    if not m.ok:
        return m.status.value, None, None, None, ms, source
    return "ok", m.T_r1_from_r2, m.T_r1_from_cap, m.covariance, ms, source


def measure_pair(
    state: dict[str, Any],
    s: VisionSample,
    left: np.ndarray,
    right: np.ndarray,
    known: SceneState | None = None,
) -> Measured:
    """Undistort and measure one pair with the algorithm in ``state`` (``_algorithm``);
    ``known``: the sample's scene as the chaser knows it, if at hand."""
    from capturekit.vision.context import frame_info

    sc = state["scenario"]
    if known is None:
        known = scene_at(sc, s, rendered=False)
    algorithm = _algorithm(state, known)
    left, right = state["undistort"].pair(left, right)
    t0 = time.perf_counter()
    m = algorithm.measure(left, right, frame_info(sc, known, s.encoder_angles_rad))
    ms = (time.perf_counter() - t0) * 1e3
    return _measured(m, ms, str(getattr(algorithm, "last_source", "")))


RenderPair = Callable[[tuple[PixelBox, PixelBox] | None], tuple[np.ndarray, np.ndarray]]
"""Renders the sample's pair: only the boxes' pixels (the rest 0), or all (None)."""


def measure_rendered(state: dict[str, Any], s: VisionSample, render: RenderPair) -> Measured:
    """``measure_pair`` of the pair ``render`` gives, rendering only the pixels the
    algorithm reads while it tracks (``vision.interface.RegionTracker``; ``state["regions"]``
    on, images without lens distortion): the same result bit for bit, the whole pair
    rendered again where the target is lost."""
    from capturekit.vision.context import frame_info
    from capturekit.vision.interface import RegionTracker

    sc = state["scenario"]
    known = scene_at(sc, s, rendered=False)
    algorithm = _algorithm(state, known)
    regions = None
    tracker = isinstance(algorithm, RegionTracker) and not state["undistort"].active
    if state.get("regions") and tracker:
        regions = algorithm.tracking_region()
    if regions is None:
        return measure_pair(state, s, *render(None), known)
    info = frame_info(sc, known, s.encoder_angles_rad)
    t0 = time.perf_counter()
    m = algorithm.track(*render(regions), info)
    ms = (time.perf_counter() - t0) * 1e3
    if m is not None:
        return _measured(m, ms, str(getattr(algorithm, "last_source", "")))
    status, T2, Tc, cov, ms_full, source = measure_pair(state, s, *render(None), known)
    return status, T2, Tc, cov, ms + ms_full, source


def measure_from_ring(s: VisionSample, slot: int, known: SceneState) -> Measured:
    buf = _MEASURE["ring"]
    return measure_pair(_MEASURE, s, np.array(buf[slot, 0]), np.array(buf[slot, 1]), known)


# ---- the processes' loops --------------------------------------------------------------

READY = -1  # the message of a process that is set up (frames count from 0)


def _error(e: BaseException) -> str:
    import traceback

    return "".join(traceback.format_exception(e)).rstrip()


def _next_message(conns: list[Any]) -> list[Any]:
    """The connections among ``conns`` with a message; none when the loop's process is gone
    (a worker must not outlive it)."""
    from multiprocessing import parent_process
    from multiprocessing.connection import wait

    parent = parent_process()
    ready = wait([*conns, *([parent.sentinel] if parent is not None else [])])
    return [c for c in conns if c in ready] if all(c in conns for c in ready) else []


def _render_main(scenario: Scenario, ring: ImageRing, jobs: Any, rendered: Any) -> None:
    """A render worker: once set up it says READY, then renders the samples from ``jobs``
    (None: stop) into the ring, each announced on ``rendered`` to the measuring process."""
    init_render_worker(scenario, ring)
    rendered.send(READY)
    while _next_message([jobs]) and (job := jobs.recv()) is not None:
        s, slot = job
        try:
            known = render_into_ring(s, slot)
            rendered.send((s, slot, known, None))
        except Exception as e:
            rendered.send((s, slot, None, _error(e)))
    rendered.send(None)


def _measure_main(
    scenario: Scenario,
    calibration: StereoCalibration,
    algorithm: str,
    ring: ImageRing,
    rendered: list[Any],
    results: Any,
) -> None:
    """The measuring process: the rendered pairs measured in image order (until every
    render worker has said None), each result sent on ``results`` as (frame, measurement
    or None, error or None); (READY, None, None) first, once it and every render worker
    are set up."""
    init_measurer(scenario, calibration, algorithm, ring)
    waiting: dict[int, tuple[VisionSample, int, SceneState | None, str | None]] = {}
    next_frame = 0
    open_conns = list(rendered)
    not_ready = set(range(len(rendered)))
    while open_conns and (ready := _next_message(open_conns)):
        for conn in ready:
            if (msg := conn.recv()) is None:
                open_conns.remove(conn)
            elif msg == READY:
                not_ready.discard(rendered.index(conn))
                if not not_ready:
                    results.send((READY, None, None))
            else:
                waiting[msg[0].frame] = msg
        while next_frame in waiting:
            s, slot, known, error = waiting.pop(next_frame)
            next_frame += 1
            if error is None and known is not None:
                try:
                    results.send((s.frame, measure_from_ring(s, slot, known), None))
                    continue
                except Exception as e:
                    error = _error(e)
            results.send((s.frame, None, error or "the render worker gave no scene"))


# ---- the loop's side -------------------------------------------------------------------

# What a vision process imports before it is set up: preloaded once by the fork server.
_PRELOAD = [
    "capturekit.stages._vision_pipeline",
    "capturekit.render.renderer",
    "capturekit.vision.algorithms",
    "capturekit.vision.context",
    "capturekit.vision.features.contour_handover",
]


def _context() -> Any:
    """The processes' start method: a fork server that has imported the modules they need
    (a process then starts in ~0.2 s instead of importing numpy, scipy, OpenGL and OpenCV
    itself, 1–2 s each; the server starts once per Python process), else spawn. Nothing
    of the loop's process is forked: the server is a fresh interpreter."""
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return get_context("spawn")
    ctx = get_context("forkserver")
    ctx.set_forkserver_preload(_PRELOAD)
    return ctx


class VisionPipeline:
    """Render workers and the measuring process of the module doc.

    Plain processes and pipes, no threads in the loop's process: handing a sample on and
    collecting a result are a few system calls, never a wait for the GIL. Samples go to the
    render workers in turn.
    """

    def __init__(
        self, scenario: Scenario, calibration: StereoCalibration, algorithm: str, workers: int
    ):
        cams, vis = scenario.cameras, scenario.vision
        # Frames in flight: those within the latency, the one sampled at the instant the
        # oldest is collected, and a margin; twice that many slots.
        in_flight = math.ceil(vis.latency_s * vis.rate_hz - 1e-9) + 2
        self.ring, self._shm = ImageRing.create(2 * in_flight, cams.height_px, cams.width_px)
        self.workers = workers
        ctx = _context()
        jobs = [ctx.Pipe(duplex=False) for _ in range(workers)]  # (read, write)
        rendered = [ctx.Pipe(duplex=False) for _ in range(workers)]
        self._results, results_w = ctx.Pipe(duplex=False)
        self._jobs = [w for _, w in jobs]
        self._renderers = [
            ctx.Process(
                target=_render_main,
                args=(scenario, self.ring, jobs[k][0], rendered[k][1]),
                name=f"capturekit-render-{k}",
                daemon=True,
            )
            for k in range(workers)
        ]
        self._measurer = ctx.Process(
            target=_measure_main,
            args=(scenario, calibration, algorithm, self.ring, [r for r, _ in rendered], results_w),
            name="capturekit-measure",
            daemon=True,
        )
        # Started now: they import and set up while the loop's process builds the rest.
        for proc in (*self._renderers, self._measurer):
            proc.start()
        for conn in (*(r for r, _ in jobs), *(c for pair in rendered for c in pair), results_w):
            conn.close()  # the children's ends: a child's exit then closes its pipes
        self._done: dict[int, Measured] = {}
        self._submitted = 0
        self._collected = 0  # frames before this one have their results
        self._ready = False

    def submit(self, s: VisionSample) -> int:
        """Start sample ``s`` (frames in order from 0); its frame, for ``result``."""
        if s.frame != self._submitted:
            raise ValueError(f"vision pipeline: frame {s.frame} submitted, {self._submitted} due")
        while self._collected <= s.frame - self.ring.slots:
            self.result(self._collected)  # its slot is free once it has been measured
        self._jobs[s.frame % self.workers].send((s, s.frame % self.ring.slots))
        self._submitted += 1
        return s.frame

    def wait_ready(self) -> float:
        """Wait until every process is set up (imports, renderer, algorithm); the seconds
        waited."""
        t0 = time.perf_counter()
        while not self._ready:
            self._receive()
        return time.perf_counter() - t0

    def result(self, frame: int) -> Measured:
        """The measurement of ``frame`` (waiting for it)."""
        while frame not in self._done:
            self._receive()
        self._collected = max(self._collected, frame + 1)
        return self._done.pop(frame)

    def _receive(self) -> None:
        """One message from the measuring process (an error if a process has stopped)."""
        from multiprocessing.connection import wait

        procs = (*self._renderers, self._measurer)
        ready = wait([self._results, *(p.sentinel for p in procs)])
        if self._results not in ready:
            dead = [f"{p.name} (exit code {p.exitcode})" for p in procs if not p.is_alive()]
            raise CaptureKitError(f"vision in the loop: {', '.join(dead)} stopped")
        k, measured, error = self._results.recv()
        if error is not None:
            raise CaptureKitError(f"vision in the loop, frame {k}: {error}")
        if k == READY:
            self._ready = True
        else:
            self._done[k] = measured

    def close(self) -> None:
        """Stop the processes and remove the ring. Whatever they still do is for results
        nobody waits for, so they are terminated, not asked to finish."""
        for proc in (*self._renderers, self._measurer):
            if proc.is_alive():
                proc.terminate()
        for proc in (*self._renderers, self._measurer):
            proc.join(5.0)
            if proc.is_alive():
                proc.kill()
                proc.join()
        for conn in (*self._jobs, self._results):
            conn.close()
        self._shm.close()
        self._shm.unlink()
