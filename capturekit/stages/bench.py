"""Benchmarks. Each figure is a ratio against a baseline measured in the same run."""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from capturekit.core.scenario import Scenario
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
from capturekit.io.manifest import versions


def machine() -> str:
    """CPU model and core count, for quoting figures."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores"


@dataclass(frozen=True)
class BenchSimConfig:
    scenario: Scenario
    out: Path


@dataclass(frozen=True)
class BenchSimResult:
    machine: str
    simulated_s: float
    steps: int
    dart_step_realtime: float  # baseline: bare DART steps of the same world
    loop_realtime: float  # the ground-truth loop: control, orbit forces, momentum, logging
    stage_realtime: float  # the whole stage: loop + truth.parquet + truth.bag + manifest

    def markdown(self) -> str:
        rows = [
            ("bare DART stepping (baseline)", self.dart_step_realtime),
            ("ground-truth loop", self.loop_realtime),
            ("simulate stage (loop + Parquet + bag)", self.stage_realtime),
        ]
        lines = [
            f"simulation speed, {self.steps} steps ({self.simulated_s:.1f} s simulated), "
            f"{self.machine}",
            "",
            "| what | × real time | ratio to baseline |",
            "|---|---:|---:|",
        ]
        lines += [
            f"| {name} | {rt:.1f} | {rt / self.dart_step_realtime:.3f} |" for name, rt in rows
        ]
        return "\n".join(lines)


def bench_sim(config: BenchSimConfig) -> BenchSimResult:
    """Speed of the 200 Hz ground-truth run against bare DART stepping, same run."""
    from capturekit.sim.engine import Simulator
    from capturekit.stages.simulate import SimulateConfig, simulate

    sc = config.scenario
    steps = round(sc.simulation.duration_s * sc.simulation.control_rate_hz)
    simulated = steps / sc.simulation.control_rate_hz

    world = Simulator(sc).models.world  # the same world and initial state as the runs below
    t0 = time.perf_counter()
    for _ in range(steps * sc.simulation.physics_substeps):
        world.step()
    dart_rt = simulated / (time.perf_counter() - t0)

    loop_rt = Simulator(sc).run().realtime_factor

    with tempfile.TemporaryDirectory() as tmp:
        res = simulate(SimulateConfig(sc, Path(tmp) / "run", quiet=True))
    stage_rt = simulated / res.wall_time_s

    result = BenchSimResult(machine(), simulated, steps, dart_rt, loop_rt, stage_rt)
    ensure_run_folder(config.out.parent)
    payload = {"benchmark": "sim", **asdict(result), "versions": versions()}
    atomic_write_bytes(config.out, (json.dumps(payload, indent=2) + "\n").encode())
    return result
