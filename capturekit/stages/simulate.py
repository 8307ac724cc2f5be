"""Stage ``simulate``: DART ground truth of the approach, as Parquet, rosbag2 and manifest."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.tf_tree import tf_tree
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.parquet import write_truth
from capturekit.io.rosbag import write_truth_bag
from capturekit.io.scenario_file import write_scenario
from capturekit.io.urdf import robot_descriptions, write_urdf
from capturekit.stages._common import progress, record_stage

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
    from capturekit.sim.engine import Simulator  # dartpy: heavy, imported only here

    scenario, run_dir = config.scenario, ensure_run_folder(config.run_dir)
    t_start = time.perf_counter()
    write_scenario(run_dir / SCENARIO_TOML, scenario)
    sim = Simulator(scenario)
    n_steps = round(scenario.simulation.duration_s * scenario.simulation.control_rate_hz)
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
        "epoch_utc": scenario.simulation.epoch_utc,
    }
    write_truth(run_dir / TRUTH_PARQUET, result.truth, meta)
    dynamic, statics = tf_tree(scenario, result.truth)
    descriptions = robot_descriptions(scenario)
    write_urdf(run_dir / CHASER_URDF, descriptions["/robot_description"])
    write_urdf(run_dir / TARGET_URDF, descriptions["/target_description"])
    write_truth_bag(
        run_dir / TRUTH_BAG,
        result.truth,
        dynamic,
        statics,
        epoch_ns=scenario.simulation.epoch_ns,
        descriptions=descriptions,
    )
    wall = time.perf_counter() - t_start
    record_stage(
        run_dir,
        "simulate",
        scenario,
        wall_time_s=wall,
        artifacts=[SCENARIO_TOML, TRUTH_PARQUET, TRUTH_BAG, CHASER_URDF, TARGET_URDF],
        extra={"steps": result.steps, "loop_realtime_factor": round(result.realtime_factor, 2)},
    )
    return SimulateResult(run_dir, result.truth, result.steps, wall, result.realtime_factor)
