"""Stage ``simulate``: DART ground truth of the approach, as Parquet, rosbag2 and manifest."""

from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.tf_tree import tf_tree
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.errors import ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.parquet import TRUTH_SCHEMA, open_table, read_truth
from capturekit.io.rosbag import open_truth_bag
from capturekit.io.scenario_file import write_scenario
from capturekit.io.urdf import robot_descriptions, write_urdf
from capturekit.stages._common import Staging, progress, record_stage, refuse_imported, staging

log = logging.getLogger(__name__)

TRUTH_PARQUET = catalog.TRUTH_PARQUET.path
TRUTH_BAG = catalog.TRUTH_BAG.path
CHASER_URDF = catalog.CHASER_URDF.path
TARGET_URDF = catalog.TARGET_URDF.path
SCENARIO_TOML = catalog.SCENARIO_TOML.path


@dataclass(frozen=True)
class SimulateConfig:
    """Inputs of ``simulate``: the resolved scenario and where the run lives."""

    scenario: Scenario
    run_dir: Path
    quiet: bool = False


@dataclass(frozen=True)
class SimulateResult:
    run_dir: Path
    end_time_s: float
    steps: int
    wall_time_s: float
    loop_realtime_factor: float

    @property
    def truth(self) -> TruthTrajectory:
        """The truth, read back from ``truth.parquet`` (the stage streams it there)."""
        return read_truth(self.truth_path)[0]

    @property
    def truth_path(self) -> Path:
        return self.run_dir / TRUTH_PARQUET

    @property
    def bag_path(self) -> Path:
        return self.run_dir / TRUTH_BAG


def simulate(config: SimulateConfig) -> SimulateResult:
    """Run the ground-truth approach and write truth.parquet, truth.bag and the manifest."""
    from capturekit.sim.engine import STREAM_BLOCK_ROWS, Simulator  # dartpy: heavy, only here
    from capturekit.sim.resources import check_resources

    scenario, run_dir = config.scenario, ensure_run_folder(config.run_dir)
    refuse_imported(run_dir, "simulate")  # a recording's folder: nothing to simulate over it
    t_start = time.perf_counter()
    n_steps = round(scenario.simulation.duration_s * scenario.simulation.control_rate_hz)
    # Before any work. simulate streams (its memory is that of one block), and so do render
    # and replay; the report reads the truth's columns it draws. The guard still sizes the
    # run as the unstreamed simulation held it (a deliberately conservative bound: it
    # refuses the 18 million steps of 3600 s at 5000 Hz), and its files on the disk.
    check_resources(n_steps)
    check_disk(run_dir, n_steps)
    with staging(run_dir, "simulate") as staged:
        return _simulate(config, Simulator(scenario), n_steps, STREAM_BLOCK_ROWS, t_start, staged)


def _simulate(
    config: SimulateConfig,
    sim: Any,
    n_steps: int,
    block_rows: int,
    t_start: float,
    staged: Staging,
) -> SimulateResult:
    """The run of ``simulate``; its outputs are written to ``staged``."""
    scenario, run_dir = config.scenario, config.run_dir
    write_scenario(staged.path(SCENARIO_TOML), scenario)
    meta = {
        "scenario": scenario.scenario.name,
        "scenario_sha256": scenario.digest(),
        "seed": scenario.seed,
        "control_rate_hz": scenario.simulation.control_rate_hz,
        "epoch_utc": scenario.simulation.epoch_utc,
    }
    descriptions = robot_descriptions(scenario)
    write_urdf(staged.path(CHASER_URDF), descriptions["/robot_description"])
    write_urdf(staged.path(TARGET_URDF), descriptions["/target_description"])
    # The truth streams to truth.parquet (a row group per block) and truth.bag as it is
    # simulated: memory stays flat in the mission's length.
    with (
        open_table(
            staged.path(TRUTH_PARQUET), TruthTrajectory.column_specs(), TRUTH_SCHEMA, meta
        ) as table,
        open_truth_bag(
            staged.path(TRUTH_BAG),
            epoch_ns=scenario.simulation.epoch_ns,
            descriptions=descriptions,
        ) as bag,
        progress(n_steps, "simulate", "step", config.quiet) as bar,
    ):

        def sink(block: TruthTrajectory) -> None:
            table.write(block.to_columns())
            bag.write(block, *tf_tree(scenario, block))

        result = sim.run_streamed(
            sink, progress=lambda k, n: bar.update(k - bar.n), block_rows=block_rows
        )
    log.info(
        "simulated %.1f s in %.2f s of wall time (%.1f× real time)",
        result.end_time_s,
        result.wall_time_s,
        result.realtime_factor,
    )
    wall = time.perf_counter() - t_start
    record_stage(
        run_dir,
        "simulate",
        scenario,
        wall_time_s=wall,
        artifacts=[SCENARIO_TOML, TRUTH_PARQUET, TRUTH_BAG, CHASER_URDF, TARGET_URDF],
        extra={"steps": result.steps, "loop_realtime_factor": round(result.realtime_factor, 2)},
        staged=staged,
    )
    return SimulateResult(run_dir, result.end_time_s, result.steps, wall, result.realtime_factor)


BYTES_PER_STEP_ON_DISK = 1_700
"""truth.parquet and truth.bag per control step. Measured: the folder of a 600 s run at
200 Hz (120,000 steps) holds 190 MB (``du -sh``)."""


def check_disk(run_dir: Path, n_steps: int) -> None:
    """ScenarioError before any work where the run's files would not fit on the disk."""
    need = n_steps * BYTES_PER_STEP_ON_DISK
    free = shutil.disk_usage(run_dir).free
    if need > free:
        raise ScenarioError(
            f"simulation.duration_s × simulation.control_rate_hz: {n_steps:,} control steps "
            f"write about {need / 1e9:.1f} GB, more than the {free / 1e9:.1f} GB free in "
            f"{run_dir}; shorten the run or lower the rate"
        )
