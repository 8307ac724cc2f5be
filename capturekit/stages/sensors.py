"""Measurement sources of the closed loop: vision in the loop, ideal poses, recorded errors.

Each is a simulator ``Sampler`` (it sees the truth at the vision instants) and the GNC's
``MeasurementSource`` (it hands out results once ``vision.latency_s`` has passed):

- ``VisionSource`` renders the stereo pair at each vision instant and measures it with
  the chosen algorithm: the offline stages' code (``render.worker``, ``vision.algorithms``,
  ``stages.measure``'s context, undistortion and per-frame knowledge). Pairs render in
  worker processes while the simulation runs on; they are measured in image order in
  this process, since the algorithms track from frame to frame.
- ``TruthSource`` gives the exact poses (ideal measurements).
- ``RecordedSource`` replays a recorded run's measurement errors: the error of recorded
  frame k (measured ⊖ true, position in Σ_R1, attitude in Σ_R2) applied to the pose of
  this run at frame k, with its status. Filter studies without rendering.
"""

from __future__ import annotations

import logging
import os
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.config.scenario import Scenario
from capturekit.core.gnc.closed_loop import Arrival
from capturekit.core.mission.scene import SceneState, scene_state
from capturekit.core.mission.truth import transform_from_columns
from capturekit.core.spatial.frames import FloatArray, quat_wxyz_from_rotation, transform
from capturekit.errors import ArtifactError
from capturekit.io import catalog
from capturekit.io.parquet import read_table

log = logging.getLogger(__name__)

# Where an out-of-view target is put for rendering: far outside every frustum.
_AWAY_XYZ = np.array([1.0e4, 1.0e4, 1.0e4])


def _T(rotvec: ArrayLike, position: ArrayLike) -> FloatArray:
    """A FreeJoint's pose from its DART positions (rotation vector, position)."""
    return transform(Rotation.from_rotvec(np.asarray(rotvec, float)).as_matrix(), position)


@dataclass(frozen=True)
class _Sample:
    frame: int
    time_s: float
    chaser_q: FloatArray
    target_q: FloatArray


class _DelayedSource:
    """Samples at the vision rate; results handed out ``latency_s`` after the image time."""

    def __init__(
        self,
        scenario: Scenario,
        T_base_from_r1: FloatArray,
        T_target_from_r2: FloatArray,
        T_target_from_cap: FloatArray,
    ):
        self.scenario = scenario
        self.rate_hz = scenario.vision.rate_hz
        self.latency_s = scenario.vision.latency_s
        self.T_base_from_r1 = T_base_from_r1
        self.T_target_from_r2 = T_target_from_r2
        self.T_target_from_cap = T_target_from_cap
        self._pending: deque[tuple[_Sample, Any]] = deque()
        self._frame = 0
        self.truth: list[tuple[int, float, FloatArray, FloatArray]] = []  # frame, t, T_r2, T_cap

    def truth_poses(
        self, chaser_q: FloatArray, target_q: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """(T_r1_from_r2, T_r1_from_cap) of the simulator's state."""
        T_w_r1 = _T(chaser_q[:3], chaser_q[3:6]) @ self.T_base_from_r1
        T_w_t = _T(target_q[:3], target_q[3:6])
        T_r1_w = np.linalg.inv(T_w_r1)
        return T_r1_w @ T_w_t @ self.T_target_from_r2, T_r1_w @ T_w_t @ self.T_target_from_cap

    def in_outage(self, time_s: float) -> bool:
        return any(o.start_s <= time_s < o.end_s for o in self.scenario.vision.outages)

    def sample(self, time_s: float, chaser_q: FloatArray, target_q: FloatArray) -> None:
        s = _Sample(self._frame, time_s, np.array(chaser_q, float), np.array(target_q, float))
        self._frame += 1
        T2, Tc = self.truth_poses(s.chaser_q, s.target_q)
        self.truth.append((s.frame, time_s, T2, Tc))
        self._pending.append((s, self._submit(s)))

    def _submit(self, s: _Sample) -> Any:
        return None

    def _resolve(self, s: _Sample, job: Any) -> Arrival:
        raise NotImplementedError

    def arrivals(self, time_s: float) -> list[Arrival]:
        out = []
        while self._pending and self._pending[0][0].time_s + self.latency_s <= time_s + 1e-9:
            s, job = self._pending.popleft()
            out.append(self._resolve(s, job))
        return out

    def close(self) -> None:
        self._pending.clear()


class TruthSource(_DelayedSource):
    """Ideal measurements: the exact poses at the image time (outages respected)."""

    def _resolve(self, s: _Sample, job: Any) -> Arrival:
        if self.in_outage(s.time_s):
            return Arrival(s.frame, s.time_s, "out_of_view", None)
        T2, Tc = self.truth_poses(s.chaser_q, s.target_q)
        return Arrival(s.frame, s.time_s, "ok", T2, Tc)


class RecordedSource(_DelayedSource):
    """A recorded run's measurement errors, frame by frame, on this run's poses."""

    def __init__(self, *args: Any, run_dir: Path):
        super().__init__(*args)
        m_path, f_path = (
            catalog.MEASUREMENTS_PARQUET.under(run_dir),
            catalog.FRAMES_PARQUET.under(run_dir),
        )
        for p in (m_path, f_path):
            if not p.exists():
                raise ArtifactError(f"{p}: not found (--sensing recorded needs measure's output)")
        meas, _ = read_table(m_path, "capturekit.measurements/1")
        truth, _ = read_table(f_path, "capturekit.frames/1")
        self._errors: dict[int, tuple[str, FloatArray | None, FloatArray | None]] = {}
        for i, frame in enumerate(meas["frame"].tolist()):
            status = str(meas["status"][i])
            if status != "ok":
                self._errors[int(frame)] = (status, None, None)
                continue
            errs = []
            for prefix in ("r1_r2", "r1_cap"):
                Tm = transform_from_columns(meas, prefix, i)
                Tt = transform_from_columns(truth, prefix, int(frame))
                E = np.eye(4)
                E[:3, :3] = Tt[:3, :3].T @ Tm[:3, :3]
                E[:3, 3] = Tm[:3, 3] - Tt[:3, 3]
                errs.append(E)
            self._errors[int(frame)] = (status, errs[0], errs[1])

    def _resolve(self, s: _Sample, job: Any) -> Arrival:
        if self.in_outage(s.time_s):
            return Arrival(s.frame, s.time_s, "out_of_view", None)
        rec = self._errors.get(s.frame)
        if rec is None:
            return Arrival(s.frame, s.time_s, "not_recorded", None)
        status, E2, Ec = rec
        if E2 is None or Ec is None:
            return Arrival(s.frame, s.time_s, status, None)
        T2, Tc = self.truth_poses(s.chaser_q, s.target_q)
        return Arrival(s.frame, s.time_s, "ok", _apply_error(T2, E2), _apply_error(Tc, Ec))


def _apply_error(T: FloatArray, E: FloatArray) -> FloatArray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3] @ E[:3, :3]
    out[:3, 3] = T[:3, 3] + E[:3, 3]
    return out


class VisionSource(_DelayedSource):
    """Rendered and measured stereo pairs (module doc)."""

    def __init__(
        self,
        *args: Any,
        calibration: StereoCalibration,
        algorithm: str,
        workers: int,
    ):
        super().__init__(*args)
        from capturekit.stages.measure import undistorter
        from capturekit.vision.algorithms import get_algorithm

        sc = self.scenario
        self._factory = get_algorithm(algorithm)
        self.algorithm_name = algorithm
        self._calibration = calibration
        self._undistort = undistorter(sc, calibration)
        self._algorithm: Any = None
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None
        if workers >= 1:
            self._pool = ProcessPoolExecutor(
                workers,
                mp_context=get_context("spawn"),
                initializer=_init_worker,
                initargs=(sc,),
            )
        else:
            from capturekit.render.worker import init_worker

            init_worker(sc)
        self.measure_ms: list[float] = []

    def scene(self, s: _Sample) -> SceneState:
        q_c, q_t = s.chaser_q, s.target_q
        base_quat = quat_wxyz_from_rotation(Rotation.from_rotvec(q_c[:3]))
        target_quat = quat_wxyz_from_rotation(Rotation.from_rotvec(q_t[:3]))
        target_xyz = q_t[3:6] if not self.in_outage(s.time_s) else _AWAY_XYZ
        return scene_state(self.scenario, q_c[3:6], base_quat, q_c[6:12], target_xyz, target_quat)

    def _frame_columns(self, s: _Sample) -> dict[str, np.ndarray]:
        """The truth columns the offline context reads (one row: this frame)."""
        q_c, q_t = s.chaser_q, s.target_q
        bq = quat_wxyz_from_rotation(Rotation.from_rotvec(q_c[:3]))
        tq = quat_wxyz_from_rotation(Rotation.from_rotvec(q_t[:3]))
        cols: dict[str, np.ndarray] = {}
        for i, c in enumerate("xyz"):
            cols[f"base_position_{c}"] = np.array([q_c[3 + i]])
            cols[f"target_position_{c}"] = np.array([q_t[3 + i]])
        for i, c in enumerate("wxyz"):
            cols[f"base_quat_{c}"] = np.array([bq[i]])
            cols[f"target_quat_{c}"] = np.array([tq[i]])
        for k in range(6):
            cols[f"joint_angle_{k + 1}"] = np.array([q_c[6 + k]])
        return cols

    def _submit(self, s: _Sample) -> Any:
        from capturekit.render.worker import render_pair

        state = self.scene(s)
        if self._pool is None:
            return render_pair(s.frame, state, False)
        return self._pool.submit(_render_noisy, s.frame, state)

    def _resolve(self, s: _Sample, job: Any) -> Arrival:
        import time

        from capturekit.stages.measure import frame_info, vision_context

        noisy = job.result() if isinstance(job, Future) else job[1]
        cols = self._frame_columns(s)
        if self._algorithm is None:
            # The operator's reference points and the lighting from the first frame, as in
            # the offline stage.
            self._algorithm = self._factory(vision_context(self.scenario, self._calibration, cols))  # type: ignore[arg-type]
        left, right = self._undistort.pair(noisy[0], noisy[1])
        t0 = time.perf_counter()
        m = self._algorithm.measure(left, right, frame_info(self.scenario, cols, 0))
        self.measure_ms.append((time.perf_counter() - t0) * 1e3)
        if not m.ok:
            return Arrival(s.frame, s.time_s, m.status.value, None)
        return Arrival(s.frame, s.time_s, "ok", m.T_r1_from_r2, m.T_r1_from_cap)

    def close(self) -> None:
        super().close()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _init_worker(scenario: Scenario) -> None:
    from capturekit.render.worker import init_worker

    init_worker(scenario, pooled=True)


def _render_noisy(index: int, state: SceneState) -> list[np.ndarray]:
    from capturekit.render.worker import render_pair

    return render_pair(index, state, False)[1]


def default_workers(requested: int) -> int:
    """Rendering processes: as configured, else one per core."""
    return requested or (os.cpu_count() or 1)
