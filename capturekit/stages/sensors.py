"""Vision in the closed loop: the stereo pair rendered and measured at each vision instant.

``VisionSource`` composes the render layer (``render.worker``: the offline stage's images)
and the vision layer (``vision.algorithms``, ``vision.interface`` and ``vision.context``:
the offline stage's context, undistortion and per-frame knowledge), so it lives here,
above both; the delivery after the latency is ``sim.sensors.DelayedSource``'s. Pairs
render in worker processes while the simulation runs on; they are measured in image order
in this process, since the algorithms track from frame to frame. ``recorded_source`` reads a
recorded run's tables for ``sim.sensors.RecordedSource``.
"""

from __future__ import annotations

import logging
import os
import time
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.gnc.closed_loop import Arrival
from capturekit.core.mission.scene import SceneState, scene_state
from capturekit.core.spatial.frames import quat_wxyz_from_rotation
from capturekit.errors import ArtifactError
from capturekit.io import catalog
from capturekit.io.parquet import read_table
from capturekit.sim.sensors import DelayedSource, RecordedSource, VisionSample, recorded_errors

if TYPE_CHECKING:
    from capturekit.vision.interface import Algorithm

log = logging.getLogger(__name__)

# Where an out-of-view target is put for rendering: far outside every frustum.
_AWAY_XYZ = np.array([1.0e4, 1.0e4, 1.0e4])


def recorded_source(*args: Any, run_dir: Path) -> RecordedSource:
    """A ``RecordedSource`` on the measurement errors of the run in ``run_dir``."""
    m_path, f_path = (
        catalog.MEASUREMENTS_PARQUET.under(run_dir),
        catalog.FRAMES_PARQUET.under(run_dir),
    )
    for p in (m_path, f_path):
        if not p.exists():
            raise ArtifactError(f"{p}: not found (--sensing recorded needs measure's output)")
    meas, _ = read_table(m_path, catalog.MEASUREMENTS_PARQUET.schema_id)
    truth, _ = read_table(f_path, catalog.FRAMES_PARQUET.schema_id)
    return RecordedSource(*args, errors=recorded_errors(meas, truth))


class VisionSource(DelayedSource):
    """Rendered and measured stereo pairs (module doc)."""

    def __init__(
        self,
        *args: Any,
        calibration: StereoCalibration,
        algorithm: str,
        workers: int,
    ):
        super().__init__(*args)
        from capturekit.vision.algorithms import get_algorithm
        from capturekit.vision.context import undistorter

        sc = self.scenario
        self._factory = get_algorithm(algorithm)
        self.algorithm_name = algorithm
        self._calibration = calibration
        self._undistort = undistorter(sc, calibration)
        self._algorithm: Algorithm | None = None
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None
        self._started: list[Future[bool]] = []
        if workers >= 1:
            from capturekit.render.process import start_render_process
            from capturekit.render.worker import worker_ready

            self._pool = ProcessPoolExecutor(
                workers,
                mp_context=get_context("spawn"),
                initializer=start_render_process,
                initargs=(os.getpid(), sc),
            )
            # Start them all now; until they have, the pairs render here (``_submit``).
            self._started = [self._pool.submit(worker_ready) for _ in range(workers)]
        else:
            from capturekit.render.worker import init_worker

            init_worker(sc)
        self.measure_ms: list[float] = []

    def scene(self, s: VisionSample, rendered: bool = True) -> SceneState:
        """The scene at a sample; ``rendered``: as imaged (the target away in an outage),
        else as the chaser knows it (the truth, for the context and per-frame knowledge)."""
        q_c, q_t = s.chaser_q, s.target_q
        base_quat = quat_wxyz_from_rotation(Rotation.from_rotvec(q_c[:3]))
        target_quat = quat_wxyz_from_rotation(Rotation.from_rotvec(q_t[:3]))
        away = rendered and self.in_outage(s.time_s)
        target_xyz = _AWAY_XYZ if away else q_t[3:6]
        return scene_state(self.scenario, q_c[3:6], base_quat, q_c[6:12], target_xyz, target_quat)

    def _submit(self, s: VisionSample) -> Any:
        from capturekit.render.worker import render_noisy_pair

        state = self.scene(s)
        if self._started and not all(f.done() for f in self._started):
            from capturekit.render.worker import init_worker

            init_worker(self.scenario)  # this process's renderer, made once
        elif self._pool is not None:
            self._started = []
            return self._pool.submit(render_noisy_pair, s.frame, state)
        return render_noisy_pair(s.frame, state)

    def _resolve(self, s: VisionSample, job: Any) -> Arrival:
        from capturekit.vision.context import frame_info, vision_context

        noisy = job.result() if isinstance(job, Future) else job
        known = self.scene(s, rendered=False)
        if self._algorithm is None:
            # The operator's reference points and the lighting from the first frame, as in
            # the offline stage.
            self._algorithm = self._factory(vision_context(self.scenario, self._calibration, known))
        left, right = self._undistort.pair(noisy[0], noisy[1])
        t0 = time.perf_counter()
        m = self._algorithm.measure(left, right, frame_info(self.scenario, known))
        self.measure_ms.append((time.perf_counter() - t0) * 1e3)
        if not m.ok:
            return Arrival(s.frame, s.time_s, m.status.value, None)
        return Arrival(s.frame, s.time_s, "ok", m.T_r1_from_r2, m.T_r1_from_cap)

    def close(self) -> None:
        super().close()
        if self._pool is not None:
            # The processes exit on their own (once started): no waiting for them.
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


def default_workers(requested: int) -> int:
    """Rendering processes: as configured, else one per core."""
    return requested or (os.cpu_count() or 1)
