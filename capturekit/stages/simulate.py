"""Stage ``simulate``: DART ground truth of the approach, as Parquet, rosbag2 and manifest."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.tf_tree import tf_tree
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.parquet import write_truth
from capturekit.io.rosbag import write_truth_bag
from capturekit.io.scenario_file import write_scenario
from capturekit.stages._common import Staging, progress, record_stage, staging

log = logging.getLogger(__name__)

TRUTH_PARQUET = catalog.TRUTH_PARQUET.path
TRUTH_BAG = catalog.TRUTH_BAG.path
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
    truth: TruthTrajectory
    steps: int
    wall_time_s: float
    loop_realtime_factor: float

    @property
    def truth_path(self) -> Path:
        return self.run_dir / TRUTH_PARQUET

    @property
    def bag_path(self) -> Path:
        return self.run_dir / TRUTH_BAG


def simulate(config: SimulateConfig) -> SimulateResult:
    """Run the ground-truth approach and write truth.parquet, truth.bag and the manifest."""
    from capturekit.sim.engine import Simulator, check_resources  # dartpy: heavy

    scenario, run_dir = config.scenario, ensure_run_folder(config.run_dir)
    t_start = time.perf_counter()
    n_steps = round(scenario.simulation.duration_s * scenario.simulation.control_rate_hz)
    check_resources(n_steps)  # before any work: the run must fit in memory
    with staging(run_dir, "simulate") as staged:
        return _simulate(config, Simulator(scenario), n_steps, t_start, staged)


def _simulate(
    config: SimulateConfig, sim: Any, n_steps: int, t_start: float, staged: Staging
) -> SimulateResult:
    """The run of ``simulate``; its outputs are written to ``staged``."""
    scenario, run_dir = config.scenario, config.run_dir
    write_scenario(staged.path(SCENARIO_TOML), scenario)
    with progress(n_steps, "simulate", "step", config.quiet) as bar:
        result = sim.run(progress=lambda k, n: bar.update(k - bar.n))
    log.info(
        "simulated %.1f s in %.2f s of wall time (%.1f× real time)",
        result.truth.time_s[-1],
        result.wall_time_s,
        result.realtime_factor,
    )
    meta = {
        "scenario": scenario.scenario.name,
        "scenario_sha256": scenario.digest(),
        "seed": scenario.seed,
        "control_rate_hz": scenario.simulation.control_rate_hz,
    }
    write_truth(staged.path(TRUTH_PARQUET), result.truth, meta)
    dynamic, statics = tf_tree(scenario, result.truth)
    write_truth_bag(staged.path(TRUTH_BAG), result.truth, dynamic, statics)
    wall = time.perf_counter() - t_start
    record_stage(
        run_dir,
        "simulate",
        scenario,
        wall_time_s=wall,
        artifacts=[SCENARIO_TOML, TRUTH_PARQUET, TRUTH_BAG],
        extra={"steps": result.steps, "loop_realtime_factor": round(result.realtime_factor, 2)},
        staged=staged,
    )
    return SimulateResult(run_dir, result.truth, result.steps, wall, result.realtime_factor)
