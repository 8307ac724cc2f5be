"""Measurement models of the closed loop that need no images: delay, ideal and recorded.

Each source is a simulator ``Sampler`` (it sees the truth at the vision instants) and the
GNC's ``MeasurementSource`` (it hands out results once ``vision.latency_s`` has passed):

- ``DelayedSource`` samples at the vision rate and delivers each result ``latency_s`` after
  its image time; subclasses say what the result is (``_resolve``). Once the GNC says no
  image is needed any more (``stop_imaging``, at the grasp) it takes none.
- ``TruthSource`` gives the exact poses (ideal measurements), outages respected.
- ``RecordedSource`` replays a recorded run's measurement errors: the error of recorded
  frame k (measured ⊖ true, position in Σ_R1, attitude in Σ_R2, from ``recorded_errors``)
  applied to the pose of this run at frame k, with its status. Filter studies without
  rendering.

Vision in the loop renders and measures, so it composes the render and vision layers and
lives above them (``stages.sensors.VisionSource``, a ``DelayedSource``). Reading the
recorded tables is the stage's job too: this module takes the tables' columns.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.config.scenario import EncodersConfig, Scenario
from capturekit.core.gnc.closed_loop import Arrival
from capturekit.core.mission.truth import transform_from_columns
from capturekit.core.spatial.frames import FloatArray, transform


def T_world_from_free_joint(rotvec: ArrayLike, position_xyz: ArrayLike) -> FloatArray:
    """A FreeJoint's pose from its DART positions (rotation vector, position)."""
    return transform(Rotation.from_rotvec(np.asarray(rotvec, float)).as_matrix(), position_xyz)


def encoder_angles(config: EncodersConfig, angles_rad: ArrayLike) -> FloatArray:
    """The joint angles as the encoders read them: the true ones (6,) to the nearest count
    (``chaser.encoders.counts_per_revolution``; 0: as they are)."""
    q = np.array(angles_rad, dtype=float)
    n = config.counts_per_revolution
    if n > 0:
        step = 2.0 * math.pi / n
        q = np.round(q / step) * step
    return q


@dataclass(frozen=True)
class VisionSample:
    """The simulator's state at one vision instant: DART positions of both bodies (for the
    rendering), and the arm's joint angles as the encoders read them at that instant (for
    the vision, which masks the arm's silhouette with them; None: not read)."""

    frame: int
    time_s: float
    chaser_q: FloatArray  # rotation vector (3), position (3), joint angles (6)
    target_q: FloatArray  # rotation vector (3), position (3)
    encoder_angles_rad: FloatArray | None = None  # (6,)


class DelayedSource:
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
        self._pending: deque[tuple[VisionSample, Any]] = deque()
        self._frame = 0
        self.stopped_s: float | None = None  # ``stop_imaging``'s time: no sample after it
        self.truth: list[tuple[int, float, FloatArray, FloatArray]] = []  # frame, t, T_r2, T_cap

    def truth_poses(
        self, chaser_q: FloatArray, target_q: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """(T_r1_from_r2, T_r1_from_cap) of the simulator's state."""
        T_o2_from_r1 = T_world_from_free_joint(chaser_q[:3], chaser_q[3:6]) @ self.T_base_from_r1
        T_o2_from_target = T_world_from_free_joint(target_q[:3], target_q[3:6])
        T_r1_from_o2 = np.linalg.inv(T_o2_from_r1)
        return (
            T_r1_from_o2 @ T_o2_from_target @ self.T_target_from_r2,
            T_r1_from_o2 @ T_o2_from_target @ self.T_target_from_cap,
        )

    def in_outage(self, time_s: float) -> bool:
        return any(o.start_s <= time_s < o.end_s for o in self.scenario.vision.outages)

    def stop_imaging(self, time_s: float) -> None:
        """Take no more samples (the GNC needs no image after ``time_s``: the target is
        held); those taken before are still resolved and handed out."""
        if self.stopped_s is None:
            self.stopped_s = time_s

    def sample(self, time_s: float, chaser_q: FloatArray, target_q: FloatArray) -> None:
        if self.stopped_s is not None:
            return  # nothing rendered, measured or recorded for images nobody reads
        q_c = np.array(chaser_q, float)
        encoders = encoder_angles(self.scenario.chaser.encoders, q_c[6:12])
        s = VisionSample(self._frame, time_s, q_c, np.array(target_q, float), encoders)
        self._frame += 1
        T2, Tc = self.truth_poses(s.chaser_q, s.target_q)
        self.truth.append((s.frame, time_s, T2, Tc))
        self._pending.append((s, self._submit(s)))

    def _submit(self, s: VisionSample) -> Any:
        """Start the work for a sample (the job ``_resolve`` receives); none by default."""
        return None

    def _resolve(self, s: VisionSample, job: Any) -> Arrival:
        raise NotImplementedError

    def arrivals(self, time_s: float) -> list[Arrival]:
        out = []
        while self._pending and self._pending[0][0].time_s + self.latency_s <= time_s + 1e-9:
            s, job = self._pending.popleft()
            out.append(self._resolve(s, job))
        return out

    def close(self) -> None:
        self._pending.clear()


class TruthSource(DelayedSource):
    """Ideal measurements: the exact poses at the image time (outages respected)."""

    def _resolve(self, s: VisionSample, job: Any) -> Arrival:
        if self.in_outage(s.time_s):
            return Arrival(s.frame, s.time_s, "out_of_view", None)
        T2, Tc = self.truth_poses(s.chaser_q, s.target_q)
        return Arrival(s.frame, s.time_s, "ok", T2, Tc)


@dataclass(frozen=True)
class RecordedError:
    """One recorded frame's status and, when ok, its errors as transforms: rotation
    true⁻¹·measured (in the measured body's axes), translation measured − true (Σ_R1)."""

    status: str
    E_r2: FloatArray | None = None
    E_cap: FloatArray | None = None


def recorded_errors(
    measurements: Mapping[str, np.ndarray], frames: Mapping[str, np.ndarray]
) -> dict[int, RecordedError]:
    """Each measured frame's error against the truth of the same frame (columns of
    measurements.parquet and frames.parquet)."""
    out: dict[int, RecordedError] = {}
    for i, frame in enumerate(measurements["frame"].tolist()):
        status = str(measurements["status"][i])
        if status != "ok":
            out[int(frame)] = RecordedError(status)
            continue
        errs = []
        for prefix in ("r1_r2", "r1_cap"):
            Tm = transform_from_columns(measurements, prefix, i)
            Tt = transform_from_columns(frames, prefix, int(frame))
            E = np.eye(4)
            E[:3, :3] = Tt[:3, :3].T @ Tm[:3, :3]
            E[:3, 3] = Tm[:3, 3] - Tt[:3, 3]
            errs.append(E)
        out[int(frame)] = RecordedError(status, errs[0], errs[1])
    return out


def apply_error(T: FloatArray, E: FloatArray) -> FloatArray:
    """A recorded error on a pose: rotation on the right, translation added."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3] @ E[:3, :3]
    out[:3, 3] = T[:3, 3] + E[:3, 3]
    return out


class RecordedSource(DelayedSource):
    """A recorded run's measurement errors, frame by frame, on this run's poses."""

    def __init__(self, *args: Any, errors: Mapping[int, RecordedError]):
        super().__init__(*args)
        self._errors = dict(errors)

    def _resolve(self, s: VisionSample, job: Any) -> Arrival:
        if self.in_outage(s.time_s):
            return Arrival(s.frame, s.time_s, "out_of_view", None)
        rec = self._errors.get(s.frame)
        if rec is None:
            return Arrival(s.frame, s.time_s, "not_recorded", None)
        if rec.E_r2 is None or rec.E_cap is None:
            return Arrival(s.frame, s.time_s, rec.status, None)
        T2, Tc = self.truth_poses(s.chaser_q, s.target_q)
        return Arrival(
            s.frame, s.time_s, "ok", apply_error(T2, rec.E_r2), apply_error(Tc, rec.E_cap)
        )
