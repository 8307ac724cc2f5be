"""The simulation's records: what a run returns, and the hot loop's per-row logs."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.spatial.frames import FloatArray


@dataclass(frozen=True)
class StreamedRun:
    """What ``Simulator.run_streamed`` returns: the truth went to its sink."""

    wall_time_s: float
    steps: int
    end_time_s: float

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.end_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


@dataclass(frozen=True)
class SimulationResult:
    truth: TruthTrajectory
    wall_time_s: float
    steps: int

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        span = float(self.truth.time_s[-1] - self.truth.time_s[0])
        return span / self.wall_time_s if self.wall_time_s > 0 else float("inf")


@dataclass
class RunLog:
    """The hot loop's per-row logs (lists, appended to in place), stacked once at the end."""

    qc: list[FloatArray] = field(default_factory=list)
    dqc: list[FloatArray] = field(default_factory=list)
    qt: list[list[float]] = field(default_factory=list)
    dqt: list[list[float]] = field(default_factory=list)
    link6: list[FloatArray] = field(default_factory=list)
    hc: list[list[float]] = field(default_factory=list)
    ht: list[list[float]] = field(default_factory=list)
    cmd: list[tuple[float, ...]] = field(default_factory=list)  # base f, τ (body); joints; target

    def take(self, final: bool) -> tuple[FloatArray, ...]:
        """The rows logged so far as ``stacked`` gives them, and the logs emptied: every
        row has its command, but for the run's last row (``final``), whose command is zero."""
        n_cmd = len(self.cmd)
        out = self.stacked(n_cmd) if final else self._stacked_rows(n_cmd)
        for rows in (self.qc, self.dqc, self.qt, self.dqt, self.link6, self.hc, self.ht):
            rows.clear()
        self.cmd.clear()
        return out

    def _stacked_rows(self, n: int) -> tuple[FloatArray, ...]:
        return (
            np.array(self.qc, dtype=float),
            np.array(self.dqc, dtype=float),
            np.array(self.qt, dtype=float),
            np.array(self.dqt, dtype=float),
            np.array(self.link6, dtype=float),
            np.array(self.hc, dtype=float) + np.array(self.ht, dtype=float),
            np.asarray(self.cmd, dtype=float).reshape(n, 15),
        )

    def stacked(self, n_steps: int) -> tuple[FloatArray, ...]:
        """(qc, dqc, qt, dqt, link6, total momentum, commands) as arrays of n_steps + 1 rows
        (the commands' last row, after the last step, is zero)."""
        cmd_rows = np.zeros((n_steps + 1, 6 + 6 + 3))
        cmd_rows[:n_steps] = np.asarray(self.cmd, dtype=float).reshape(n_steps, 15)
        return (
            np.array(self.qc, dtype=float),
            np.array(self.dqc, dtype=float),
            np.array(self.qt, dtype=float),
            np.array(self.dqt, dtype=float),
            np.array(self.link6, dtype=float),
            np.array(self.hc, dtype=float) + np.array(self.ht, dtype=float),
            cmd_rows,
        )
