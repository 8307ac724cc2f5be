"""Stage ``simulate``: DART ground truth of the approach, as Parquet, rosbag2 and manifest."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.camera.pinhole import T_parent_from_camera
from capturekit.core.config.scenario import MountFrame, Scenario
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.spatial.frames import (
    FloatArray,
    invert_transform,
    quat_wxyz_from_rotation,
)
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.parquet import write_truth
from capturekit.io.rosbag import StaticFrame, write_truth_bag
from capturekit.io.scenario_file import write_scenario
from capturekit.stages._common import progress, record_stage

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


def _pose_series(T: FloatArray) -> tuple[FloatArray, FloatArray]:
    return T[..., :3, 3], quat_wxyz_from_rotation(Rotation.from_matrix(T[..., :3, :3]))


def tf_tree(
    scenario: Scenario, truth: TruthTrajectory
) -> tuple[dict[str, tuple[str, FloatArray, FloatArray]], list[StaticFrame]]:
    """The TF tree of a run: o2 → base → link1 … link6 → ee, o2 → target → r2 / cap,
    base → r1 → cameras."""
    arm = ArmGeometry.from_config(scenario.chaser)
    T_base_links = arm.link_transforms_batch(truth.joint_angles_rad)
    dynamic: dict[str, tuple[str, FloatArray, FloatArray]] = {
        "base": ("o2", truth.base_position_xyz, truth.base_quat_wxyz),
        "target": ("o2", truth.target_position_xyz, truth.target_quat_wxyz),
    }
    parent = "base"
    T_prev = np.broadcast_to(np.eye(4), T_base_links[:, 0].shape)
    for i in range(6):
        T_rel = invert_transform(T_prev) @ T_base_links[:, i]
        dynamic[f"link{i + 1}"] = (parent, *_pose_series(T_rel))
        parent, T_prev = f"link{i + 1}", T_base_links[:, i]

    def static(parent: str, child: str, T: FloatArray) -> StaticFrame:
        p, q = _pose_series(T)
        return StaticFrame(parent, child, p, q)

    frames = target_support_frames(scenario.target)
    statics = [
        static("base", "r1", arm.T_base_from_r1),
        static("link6", "ee", arm.T_link6_from_ee),
        static("target", "r2", frames.T_w_from_r2),
        static("target", "cap", frames.T_w_from_cap),
    ]
    cams = scenario.cameras
    for name, mount in (
        ("base_left", cams.base_left),
        ("base_right", cams.base_right),
        ("ee_left", cams.ee_left),
        ("ee_right", cams.ee_right),
    ):
        parent = "r1" if mount.parent is MountFrame.R1 else "ee"
        statics.append(static(parent, f"camera_{name}", T_parent_from_camera(mount)))
    return dynamic, statics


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
    }
    write_truth(run_dir / TRUTH_PARQUET, result.truth, meta)
    dynamic, statics = tf_tree(scenario, result.truth)
    write_truth_bag(run_dir / TRUTH_BAG, result.truth, dynamic, statics)
    wall = time.perf_counter() - t_start
    record_stage(
        run_dir,
        "simulate",
        scenario,
        wall_time_s=wall,
        artifacts=[SCENARIO_TOML, TRUTH_PARQUET, TRUTH_BAG],
        extra={"steps": result.steps, "loop_realtime_factor": round(result.realtime_factor, 2)},
    )
    return SimulateResult(run_dir, result.truth, result.steps, wall, result.realtime_factor)
