"""The outputs of ``stages.replay`` written as the closed loop runs: closed_loop.parquet in
row groups and closed_loop.bag message by message, one block of the simulation's truth at
a time (``Simulator.run_streamed``), so that replay's memory does not grow with the
mission's length. The few columns the mission's events are computed from (time, phase,
the true R1→R2 pose, the estimate's errors and NEES) are kept, a few numbers per GNC
record.

The rows and messages are those the whole run gave at once (``_replay_table``,
``io.rosbag_closed_loop``): the same table content and the same bag.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.core.arm.capture import T_cap_from_grasp
from capturekit.core.config.scenario import Scenario
from capturekit.core.gnc.closed_loop import ClosedLoopGNC
from capturekit.core.mission.tf_tree import StaticFrame, tf_tree
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.spatial.frames import FloatArray
from capturekit.io import catalog
from capturekit.io.parquet import TableWriter, open_table
from capturekit.io.rosbag_closed_loop import ClosedLoopBagStream, open_closed_loop_bag
from capturekit.io.urdf import robot_descriptions
from capturekit.stages._replay_table import closed_loop_columns, closed_loop_table, wrist_rows

EVENT_COLUMNS = (
    "time",
    "phase",
    *(f"r1_r2_position_{c}" for c in "xyz"),
    *(f"r1_r2_quat_{c}" for c in "wxyz"),
)
"""The table's columns the mission's events are computed from (``replay._events``)."""


class ClosedLoopWriter:
    """The sink of ``Simulator.run_streamed`` for the closed loop: each block of truth
    rows takes the GNC records of its control steps out of ``gnc.records`` and writes
    them as table rows and bag messages (``block``)."""

    def __init__(
        self,
        scenario: Scenario,
        loop: Any,
        table: TableWriter,
        bag: ClosedLoopBagStream | None,
    ) -> None:
        self._sc, self._gnc = scenario, loop.gnc
        self._hold = loop.sim.joint_hold.setpoint_rad.tolist()  # the arm's hold command
        self._wrist = loop.hooks.wrist if loop.hooks is not None else None
        self._table, self._bag = table, bag
        self.specs = closed_loop_columns(self._gnc.thrusters.count)
        self._step_s = 1.0 / scenario.simulation.control_rate_hz
        self._T_grasp = T_cap_from_grasp(scenario.capture)
        self._first_row = 0
        self._last_time_s: float | None = None  # the previous block's last row
        self._kept: dict[str, list[np.ndarray]] = {name: [] for name in EVENT_COLUMNS}
        self._err: list[FloatArray] = []  # a (rows, 6) array per block
        self._nees: list[FloatArray] = []
        self.wall_s = 0.0  # time spent writing, apart from the loop's

    def _wrist_rows(self, times_s: FloatArray) -> FloatArray:
        """``wrist_rows`` of this block's rows, the peak counted from the previous row on
        (the previous block's last one for the first)."""
        log = self._wrist.log() if self._wrist is not None else None
        if self._last_time_s is None:
            return wrist_rows(log, times_s, self._step_s)
        return wrist_rows(log, np.concatenate([[self._last_time_s], times_s]), self._step_s)[1:]

    def block(self, truth: TruthTrajectory) -> None:
        """Write the GNC records of the control steps of ``truth`` (the run's next rows)."""
        t0 = time.perf_counter()
        first, n = self._first_row, truth.n_rows
        records = self._gnc.records
        count = 0
        while count < len(records) and round(records[count].time_s / self._step_s) < first + n:
            count += 1
        block = records[:count]
        del records[:count]  # written: the loop's memory stays that of one block
        self._first_row += n
        if not block:
            self.wall_s += time.perf_counter() - t0
            return
        cols = truth.to_columns()
        n_thr = self._gnc.thrusters.count
        ks = [round(rec.time_s / self._step_s) - first for rec in block]
        times_s = np.array([rec.time_s for rec in block], dtype=float)
        table, err, nees = closed_loop_table(
            block,
            cols,
            ks,
            n_thr,
            self._step_s * 1e3,
            self._hold,
            self._T_grasp,
            self._wrist_rows(times_s),
        )
        self._err.append(np.asarray(err).reshape(-1, 6))
        self._nees.append(np.asarray(nees, dtype=float))
        self._last_time_s = float(times_s[-1])
        self._table.write(table)
        if self._bag is not None:
            sub = TruthTrajectory.from_columns({k: v[np.array(ks)] for k, v in cols.items()})
            dynamic, statics = tf_tree(self._sc, sub)
            self._bag.write(sub, table, dynamic, statics, _fused_covariance(self._gnc, block))
        for name in EVENT_COLUMNS:
            self._kept[name].append(table[name])
        self.wall_s += time.perf_counter() - t0

    def event_columns(self) -> dict[str, np.ndarray]:
        """The table's ``EVENT_COLUMNS`` over the whole run."""
        return {
            name: np.concatenate(parts) if parts else np.zeros(0)
            for name, parts in self._kept.items()
        }

    def errors(self) -> tuple[FloatArray, FloatArray]:
        """Each row's pose error (n, 6) and NEES (n,)."""
        return np.concatenate([np.zeros((0, 6)), *self._err]), np.concatenate(
            [np.zeros(0), *self._nees]
        )


def _empty_truth() -> TruthTrajectory:
    """A truth of no rows: ``tf_tree``'s fixed frames do not depend on the rows."""
    specs = TruthTrajectory.column_specs()
    return TruthTrajectory.from_columns({s.name: np.zeros(0) for s in specs})


def _fused_covariance(
    gnc: ClosedLoopGNC, records: list[Any]
) -> Callable[[int, FloatArray], FloatArray]:
    """The R the filter gave the measurement of the block's row i (its own covariance, or
    the configured model's: ``RelativeNavigationFilter.measurement_covariance``)."""

    def R(i: int, T_r1_from_r2: FloatArray) -> FloatArray:
        a = records[i].arrival
        return gnc.filter.measurement_covariance(
            T_r1_from_r2, a.covariance if a is not None else None
        )

    return R


@contextlib.contextmanager
def open_closed_loop_writer(
    paths: tuple[Path, Path | None],
    scenario: Scenario,
    loop: Any,
    meta: Mapping[str, Any],
) -> Iterator[ClosedLoopWriter]:
    """A ``ClosedLoopWriter`` of ``loop`` (``stages.replay._Loop``) onto closed_loop.parquet
    and closed_loop.bag at ``paths`` (each appears when complete; no bag where its path is
    None: the table's rows are the same)."""
    table_path, bag_path = paths
    n_thr = loop.gnc.thrusters.count
    specs = closed_loop_columns(n_thr)
    with (
        open_table(table_path, specs, catalog.CLOSED_LOOP_PARQUET.schema_id, meta) as table,
        _open_bag(bag_path, scenario, loop, specs) as bag,
    ):
        yield ClosedLoopWriter(scenario, loop, table, bag)


def _open_bag(
    path: Path | None, scenario: Scenario, loop: Any, specs: Any
) -> contextlib.AbstractContextManager[ClosedLoopBagStream | None]:
    if path is None:
        return contextlib.nullcontext()
    statics: list[StaticFrame] = tf_tree(scenario, _empty_truth())[1]
    return open_closed_loop_bag(
        path,
        statics,
        n_thrusters=loop.gnc.thrusters.count,
        gyro=any(s.name == "gyro_rate_x" for s in specs),
        wrist=loop.hooks is not None and loop.hooks.wrist is not None,
        gyro_variance_rad2_s2=loop.gyro.noise_variance_rad2_s2,
        epoch_ns=scenario.simulation.epoch_ns,
        descriptions=robot_descriptions(scenario),
    )
