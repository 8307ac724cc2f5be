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
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.core.arm.capture import T_cap_from_grasp
from capturekit.core.config.scenario import Scenario
from capturekit.core.gnc.closed_loop import ClosedLoopGNC
from capturekit.core.gnc.navigation import vision_measurement_covariance
from capturekit.core.mission.tf_tree import StaticFrame, tf_tree
from capturekit.core.mission.truth import ColumnSpec, TruthTrajectory
from capturekit.core.spatial.frames import FloatArray
from capturekit.io import catalog
from capturekit.io.parquet import TableWriter, open_table
from capturekit.io.rosbag_closed_loop import ClosedLoopBagStream, open_closed_loop_bag
from capturekit.io.urdf import robot_descriptions
from capturekit.stages._replay_table import closed_loop_columns, table_row

EVENT_COLUMNS = (
    "time",
    "phase",
    *(f"r1_r2_position_{c}" for c in "xyz"),
    *(f"r1_r2_quat_{c}" for c in "wxyz"),
)
"""The table's columns the mission's events are computed from (``replay._events``)."""


def table_columns(rows: list[list[Any]], specs: list[ColumnSpec]) -> dict[str, np.ndarray]:
    """Rows of ``table_row`` as the table's columns."""
    return {
        s.name: np.array([r[i] for r in rows], dtype=object if s.dtype == "str" else None)
        for i, s in enumerate(specs)
    }


class ClosedLoopWriter:
    """The sink of ``Simulator.run_streamed`` for the closed loop: each block of truth
    rows takes the GNC records of its control steps out of ``gnc.records`` and writes
    them as table rows and bag messages (``block``)."""

    def __init__(
        self,
        scenario: Scenario,
        gnc: ClosedLoopGNC,
        hold_rad: list[float],
        table: TableWriter,
        bag: ClosedLoopBagStream,
    ) -> None:
        self._sc, self._gnc, self._hold = scenario, gnc, hold_rad
        self._table, self._bag = table, bag
        self.specs = closed_loop_columns(gnc.thrusters.count)
        self._step_s = 1.0 / scenario.simulation.control_rate_hz
        self._T_grasp = T_cap_from_grasp(scenario.capture)
        self._first_row = 0
        self._kept: dict[str, list[np.ndarray]] = {name: [] for name in EVENT_COLUMNS}
        self._err: list[FloatArray] = []  # a (rows, 6) array per block
        self._nees: list[FloatArray] = []
        self.wall_s = 0.0  # time spent writing, apart from the loop's

    def block(self, truth: TruthTrajectory) -> None:
        """Write the GNC records of the control steps of ``truth`` (the run's next rows)."""
        t0 = time.perf_counter()
        first, n = self._first_row, truth.n_rows
        records = self._gnc.records
        count = 0
        while count < len(records) and round(records[count].time_s / self._step_s) < first + n:
            count += 1
        cols = truth.to_columns()
        n_thr = self._gnc.thrusters.count
        rows, ks, errs, nees = [], [], [], []
        for rec in records[:count]:
            k = round(rec.time_s / self._step_s) - first
            jc = rec.joint_command.tolist() if rec.joint_command is not None else self._hold
            row, err, ne = table_row(rec, cols, k, n_thr, self._step_s * 1e3, jc, self._T_grasp)
            rows.append(row)
            ks.append(k)
            errs.append(err)
            nees.append(float(ne[0]))
        del records[:count]  # written: the loop's memory stays that of one block
        self._err.append(np.array(errs).reshape(-1, 6))
        self._nees.append(np.array(nees, dtype=float))
        self._first_row += n
        if rows:
            table = table_columns(rows, self.specs)
            self._table.write(table)
            sub = TruthTrajectory.from_columns({k: v[np.array(ks)] for k, v in cols.items()})
            dynamic, statics = tf_tree(self._sc, sub)
            self._bag.write(sub, table, dynamic, statics)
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


@contextlib.contextmanager
def open_closed_loop_writer(
    paths: tuple[Path, Path],
    scenario: Scenario,
    gnc: ClosedLoopGNC,
    hold_rad: list[float],
    meta: Mapping[str, Any],
    gyro_variance_rad2_s2: float,
) -> Iterator[ClosedLoopWriter]:
    """A ``ClosedLoopWriter`` onto closed_loop.parquet and closed_loop.bag at ``paths``
    (each appears when complete)."""
    table_path, bag_path = paths
    specs = closed_loop_columns(gnc.thrusters.count)
    statics: list[StaticFrame] = tf_tree(scenario, _empty_truth())[1]
    with (
        open_table(table_path, specs, catalog.CLOSED_LOOP_PARQUET.schema_id, meta) as table,
        open_closed_loop_bag(
            bag_path,
            statics,
            n_thrusters=gnc.thrusters.count,
            gyro=any(s.name == "gyro_rate_x" for s in specs),
            vision_covariance=lambda T: vision_measurement_covariance(scenario.navigation, T),
            gyro_variance_rad2_s2=gyro_variance_rad2_s2,
            epoch_ns=scenario.simulation.epoch_ns,
            descriptions=robot_descriptions(scenario),
        ) as bag,
    ):
        yield ClosedLoopWriter(scenario, gnc, hold_rad, table, bag)
