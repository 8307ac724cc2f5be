"""Benchmark of the closed loop: speed against the ground-truth loop, latency compensation.

One run measures, on the same machine and scenario:

- the ground-truth loop (DART, ideal feedback) over the closed loop's duration: the baseline;
- the closed loop with ideal measurements (filter, thrusters, no rendering);
- the closed loop with vision in the loop, latency compensation on and off (same seed):
  speed, and the error table of both;
- the same closed loop rendered and measured in the loop's own process (as a campaign's
  workers fly it), with only the pixels the tracker reads rendered and with whole pairs:
  the same table bit for bit (checked here), and the share of the pixels drawn.

Each closed loop is the whole mission (the approach, the capture); its speed is given for
the stage (set-up, loop, outputs), for its loop alone, and for the approach alone (the
loop from its start to the desired pose, timed in the same run). With vision, the share of
the loop's time spent waiting for vision results says whether the loop was serialised on
rendering and measuring.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from capturekit.core.config.scenario import Scenario
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
from capturekit.io.manifest import machine, versions
from capturekit.io.parquet import same_content
from capturekit.io.published import read_published


@dataclass(frozen=True)
class BenchReplayConfig:
    scenario: Scenario
    out: Path  # JSON; the Markdown table goes beside it
    algorithm: str = "subpixel"
    quiet: bool = False


@dataclass(frozen=True)
class Speed:
    """One closed-loop run's speed (× real time): the stage, its loop, the approach."""

    stage: float
    loop: float
    approach: float | None  # None: the desired pose was not reached
    vision_wait_s: float | None = None  # of the loop's wall time
    loop_wall_s: float = 0.0
    vision_start_wait_s: float | None = None  # before the loop, the processes' set-up

    @staticmethod
    def of(result: Any, duration_s: float, stage_wall_s: float) -> Speed:
        reached = result.events.reached_desired_pose_s
        approach_wall = result.approach_wall_s
        return Speed(
            stage=duration_s / stage_wall_s,
            loop=duration_s / result.loop_wall_s,
            approach=reached / approach_wall if reached and approach_wall else None,
            vision_wait_s=result.vision_wait_s,
            loop_wall_s=result.loop_wall_s,
            vision_start_wait_s=result.vision_start_wait_s,
        )


@dataclass(frozen=True)
class BenchReplayResult:
    machine: str
    simulated_s: float
    truth_loop_realtime: float  # baseline
    ideal_sensing_realtime: float  # the whole stage, as the rows below
    vision_realtime: float
    vision_uncompensated_realtime: float
    render_workers: int
    events_compensated: dict[str, Any]
    events_uncompensated: dict[str, Any]
    ideal_sensing: Speed | None = None
    vision: Speed | None = None
    in_process_regions: Speed | None = None  # one process, the tracker's pixels only
    in_process_whole: Speed | None = None  # one process, whole pairs
    rendered_share: float | None = None  # of the pairs' pixels, with regions
    in_process_tables_equal: bool | None = None

    def markdown(self) -> str:
        base = self.truth_loop_realtime
        rows: list[tuple[str, float | None]] = [
            ("ground-truth loop, ideal feedback (baseline)", base),
        ]
        vis = f"vision in the loop ({self.render_workers} render processes + 1 measuring)"
        for name, speed, stage in (
            ("ideal measurements", self.ideal_sensing, self.ideal_sensing_realtime),
            (vis, self.vision, self.vision_realtime),
        ):
            rows.append((f"closed loop, {name}: whole mission, stage", stage))
            if speed is not None:
                rows.append((f"closed loop, {name}: whole mission, loop", speed.loop))
                rows.append((f"closed loop, {name}: approach alone, loop", speed.approach))
        rows.append(
            (
                "closed loop, vision, no latency compensation: stage",
                self.vision_uncompensated_realtime,
            )
        )
        for name, speed in (
            ("vision in one process, whole pairs rendered", self.in_process_whole),
            ("vision in one process, the tracker's regions rendered", self.in_process_regions),
        ):
            if speed is not None:
                rows.append((f"closed loop, {name}: stage", speed.stage))
                rows.append((f"closed loop, {name}: loop", speed.loop))
        lines = [
            f"closed-loop speed, {self.simulated_s:.1f} s simulated, {self.machine}",
            "",
            "| what | × real time | ratio to baseline |",
            "|---|---:|---:|",
        ]
        lines += [
            f"| {n} | {_fmt(v, digits=1)} | {_fmt(None if v is None else v / base, digits=3)} |"
            for n, v in rows
        ]
        v = self.vision
        if v is not None and v.vision_wait_s is not None and v.loop_wall_s > 0:
            start = v.vision_start_wait_s or 0.0
            lines += [
                "",
                f"vision in the loop: the loop waited {v.vision_wait_s:.2f} s for vision results "
                f"of its {v.loop_wall_s:.2f} s ({100 * v.vision_wait_s / v.loop_wall_s:.0f} %); "
                f"before it, the stage waited {start:.2f} s for the vision processes to start",
            ]
        if self.rendered_share is not None:
            same = "the same" if self.in_process_tables_equal else "NOT the same"
            lines += [
                "",
                f"regions: {100 * self.rendered_share:.1f} % of the pairs' pixels rendered; "
                f"the closed-loop table {same} bit for bit as with whole pairs",
            ]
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

    def timed(run: Path, **kw: Any) -> tuple[Speed, dict[str, Any], Any]:
        t0 = time.perf_counter()
        result = replay(ReplayConfig(sc, run, quiet=config.quiet, **kw))
        # The whole stage: set-up (DART models, rendering processes), the loop, the outputs.
        speed = Speed.of(result, duration, time.perf_counter() - t0)
        return speed, result.events.to_dict(), result

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        ideal, _, _ = timed(run, sensing=Sensing.TRUTH)
        calibrate(CalibrateConfig(sc, run, quiet=True))
        on_speed, on, _ = timed(run, algorithm=config.algorithm, latency_compensation=True)
        off_speed, off, _ = timed(run, algorithm=config.algorithm, latency_compensation=False)
        one: dict[bool, tuple[Speed, Any, Path]] = {}
        for regions in (False, True):
            own = Path(tmp) / f"run-regions-{regions}"
            shutil.copytree(run, own)
            speed, _, r = timed(
                own,
                algorithm=config.algorithm,
                latency_compensation=True,
                render_in_process=True,
                render_regions=regions,
                write_bag=False,
            )
            one[regions] = (speed, r.rendered_share, r.table_path)
        same = same_content(one[True][2], one[False][2])
    result = BenchReplayResult(
        machine(),
        duration,
        truth_rt,
        ideal.stage,
        on_speed.stage,
        off_speed.stage,
        default_workers(sc.closed_loop.render_workers),
        on,
        off,
        ideal_sensing=ideal,
        vision=on_speed,
        in_process_regions=one[True][0],
        in_process_whole=one[False][0],
        rendered_share=one[True][1],
        in_process_tables_equal=same,
    )
    ensure_run_folder(config.out.parent)
    payload = {"benchmark": "replay", **asdict(result), "versions": versions()}
    atomic_write_bytes(config.out, (json.dumps(payload, indent=2) + "\n").encode())
    atomic_write_bytes(config.out.with_suffix(".md"), (result.markdown() + "\n").encode())
    return result
