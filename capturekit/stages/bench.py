"""Benchmarks. Each figure is a ratio against a baseline measured in the same run."""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from capturekit.core.config.scenario import Scenario
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
from capturekit.io.manifest import machine, versions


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


@dataclass(frozen=True)
class BenchRenderConfig:
    scenario: Scenario
    out: Path
    frames: int = 60


@dataclass(frozen=True)
class BenchRenderResult:
    machine: str
    renderer: str
    frames: int
    render_pairs_s: float  # baseline: clean stereo pairs, one process
    noise_pairs_s: float  # noise and quantization of both images alone
    serial_pairs_s: float  # the render stage with one process (render + noise + bag)
    parallel_pairs_s: float  # the render stage with one process per core
    workers: int

    def markdown(self) -> str:
        rows = [
            ("clean render, 1 process (baseline)", self.render_pairs_s),
            ("noise + quantization only", self.noise_pairs_s),
            ("render stage, 1 process", self.serial_pairs_s),
            (f"render stage, {self.workers} processes", self.parallel_pairs_s),
        ]
        lines = [
            f"rendering speed, {self.frames} stereo pairs 512×512, {self.renderer}, {self.machine}",
            "",
            "| what | stereo pairs/s | ratio to baseline |",
            "|---|---:|---:|",
        ]
        lines += [f"| {n} | {v:.1f} | {v / self.render_pairs_s:.3f} |" for n, v in rows]
        return "\n".join(lines)


def bench_render(config: BenchRenderConfig) -> BenchRenderResult:
    """Stereo pairs per second: clean rendering (baseline), noise, and the whole stage."""
    from capturekit.core.camera.noise import add_noise, frame_rng
    from capturekit.core.mission.vision_frames import scene_at, vision_rows
    from capturekit.render.renderer import Renderer
    from capturekit.stages.render import RenderImagesConfig, render_images
    from capturekit.stages.simulate import SimulateConfig, simulate

    sc = config.scenario
    # A run just long enough for the requested frames at the vision rate.
    duration = (config.frames - 1) / sc.vision.rate_hz
    sc = replace(sc, simulation=replace(sc.simulation, duration_s=max(duration, 0.25)))
    workers = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        sim = simulate(SimulateConfig(sc, run, quiet=True))
        rows = vision_rows(sc, sim.truth)
        states = [scene_at(sc, sim.truth, int(r)) for r in rows]
        renderer = Renderer(sc)
        gl = str(renderer.ctx.info.get("GL_RENDERER", "unknown"))
        renderer.render_state(states[0], "base_left")  # warm-up
        t0 = time.perf_counter()
        images = []
        for st in states:
            images = [renderer.render_state(st, cam) for cam in ("base_left", "base_right")]
        render_rate = len(states) / (time.perf_counter() - t0)
        renderer.release()
        t0 = time.perf_counter()
        for k in range(len(states)):
            for c, img in enumerate(images):
                add_noise(img, sc.noise, frame_rng(sc.seed, k, c))
        noise_rate = len(states) / (time.perf_counter() - t0)
        serial = render_images(RenderImagesConfig(sc, run, quiet=True, workers=1)).pairs_per_s
        parallel = render_images(RenderImagesConfig(sc, run, quiet=True, workers=workers))
    result = BenchRenderResult(
        machine(), gl, len(states), render_rate, noise_rate, serial, parallel.pairs_per_s, workers
    )
    ensure_run_folder(config.out.parent)
    payload = {"benchmark": "render", **asdict(result), "versions": versions()}
    atomic_write_bytes(config.out, (json.dumps(payload, indent=2) + "\n").encode())
    return result
