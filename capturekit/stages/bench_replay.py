"""Benchmark of the closed loop: speed against the ground-truth loop, latency compensation.

One run measures, on the same machine and scenario:

- the ground-truth loop (DART, ideal feedback) over the closed loop's duration: the baseline;
- the closed loop with ideal measurements (filter, thrusters, no rendering);
- the closed loop with vision in the loop, latency compensation on and off (same seed):
  speed, and the error table of both.
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from capturekit.core.config.scenario import Scenario
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
from capturekit.io.manifest import machine, versions
from capturekit.io.published import read_published


@dataclass(frozen=True)
class BenchReplayConfig:
    scenario: Scenario
    out: Path  # JSON; the Markdown table goes beside it
    algorithm: str = "subpixel"
    quiet: bool = False


@dataclass(frozen=True)
class BenchReplayResult:
    machine: str
    simulated_s: float
    truth_loop_realtime: float  # baseline
    ideal_sensing_realtime: float
    vision_realtime: float
    vision_uncompensated_realtime: float
    render_workers: int
    events_compensated: dict[str, Any]
    events_uncompensated: dict[str, Any]

    def markdown(self) -> str:
        base = self.truth_loop_realtime
        rows = [
            ("ground-truth loop, ideal feedback (baseline)", base),
            ("closed loop, ideal measurements", self.ideal_sensing_realtime),
            (f"closed loop, vision in the loop ({self.render_workers} render processes)",
             self.vision_realtime),
            ("closed loop, vision, no latency compensation", self.vision_uncompensated_realtime),
        ]  # fmt: skip
        lines = [
            f"closed-loop speed, {self.simulated_s:.1f} s simulated, {self.machine}",
            "",
            "| what | × real time | ratio to baseline |",
            "|---|---:|---:|",
        ]
        lines += [f"| {n} | {v:.1f} | {v / base:.3f} |" for n, v in rows]
        lines += ["", "vision in the loop, same seed: latency compensation on and off", ""]
        lines += latency_table(self.events_compensated, self.events_uncompensated)
        return "\n".join(lines)


def _fmt(x: Any, scale: float = 1.0, digits: int = 2) -> str:
    return "—" if x is None else f"{x * scale:.{digits}f}"


def latency_table(on: dict[str, Any], off: dict[str, Any]) -> list[str]:
    """Markdown rows comparing two runs' events (tracking of R1→R2, estimate − truth)."""
    lines = ["| | compensated | not compensated |", "|---|---:|---:|"]

    def row(name: str, get: Any, scale: float = 1.0, digits: int = 2) -> None:
        lines.append(
            f"| {name} | {_fmt(get(on), scale, digits)} | {_fmt(get(off), scale, digits)} |"
        )

    for span, label in (("overall", "approach"), ("within_2m", "closer than 2 m")):
        row(
            f"{label}: position max (mm)", lambda e, s=span: e["tracking"][s]["position_max_m"], 1e3
        )
        row(
            f"{label}: position RMS (mm)", lambda e, s=span: e["tracking"][s]["position_rms_m"], 1e3
        )
        row(f"{label}: attitude max (°)", lambda e, s=span: e["tracking"][s]["attitude_max_deg"])
        row(f"{label}: attitude RMS (°)", lambda e, s=span: e["tracking"][s]["attitude_rms_deg"])
    paper_reached = read_published()["closed_loop"]["reached_desired_pose_s"]
    row(f"desired pose reached (s; paper {paper_reached:g})", lambda e: e["reached_desired_pose_s"])
    row("mean NEES (6 dof)", lambda e: e["nees"]["mean"])
    row("propellant (kg)", lambda e: e["propellant_kg"], digits=3)
    return lines


def bench_replay(config: BenchReplayConfig) -> BenchReplayResult:
    """Run the four cases of the module doc; write JSON and Markdown."""
    from capturekit.sim.engine import Simulator
    from capturekit.stages.calibrate import CalibrateConfig, calibrate
    from capturekit.stages.replay import ReplayConfig, Sensing, replay
    from capturekit.stages.sensors import default_workers

    sc = config.scenario
    duration = sc.closed_loop.duration_s
    truth_sc = replace(sc, simulation=replace(sc.simulation, duration_s=duration))
    truth_rt = Simulator(truth_sc).run().realtime_factor

    def timed(run: Path, **kw: Any) -> tuple[float, dict[str, Any]]:
        t0 = time.perf_counter()
        events = replay(ReplayConfig(sc, run, quiet=config.quiet, **kw)).events.to_dict()
        # The whole stage: set-up (DART models, rendering processes) and the loop.
        return duration / (time.perf_counter() - t0), events

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        ideal_rt, _ = timed(run, sensing=Sensing.TRUTH)
        calibrate(CalibrateConfig(sc, run, quiet=True))
        on_rt, on = timed(run, algorithm=config.algorithm, latency_compensation=True)
        off_rt, off = timed(run, algorithm=config.algorithm, latency_compensation=False)
    result = BenchReplayResult(
        machine(),
        duration,
        truth_rt,
        ideal_rt,
        on_rt,
        off_rt,
        default_workers(sc.closed_loop.render_workers),
        on,
        off,
    )
    ensure_run_folder(config.out.parent)
    payload = {"benchmark": "replay", **asdict(result), "versions": versions()}
    atomic_write_bytes(config.out, (json.dumps(payload, indent=2) + "\n").encode())
    atomic_write_bytes(config.out.with_suffix(".md"), (result.markdown() + "\n").encode())
    return result
