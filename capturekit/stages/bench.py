"""Benchmarks. Each figure is a ratio against a baseline measured in the same run."""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import SceneState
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
    frames: int = 240
    repeats: int = 2  # each figure is the best of this many interleaved measurements


@dataclass(frozen=True)
class RenderPathRates:
    """Stereo pairs per second of one rendering path, all measured in the same run."""

    antialiasing: str
    generator: str
    clean_pairs_s: float  # the clean float pair, one process
    noisy_pairs_s: float  # the noisy 8-bit pair (render + noise + quantization), one process
    serial_pairs_s: float  # the render stage with one process (pairs + bag + tables)
    parallel_pairs_s: float  # the render stage with one process per core
    # CPU time (all threads of the process) per pair: what other work on the machine
    # changes least.
    clean_cpu_ms: float
    noisy_cpu_ms: float


@dataclass(frozen=True)
class BenchRenderResult:
    machine: str
    renderer: str
    image_size: str
    frames: int
    workers: int
    baseline: RenderPathRates  # the previous path: 4× MSAA, numpy's noise
    current: RenderPathRates  # the scenario's path

    def markdown(self) -> str:
        b, c = self.baseline, self.current
        rows = [
            ("clean pair, 1 process", b.clean_pairs_s, c.clean_pairs_s),
            ("noisy pair (render + noise), 1 process", b.noisy_pairs_s, c.noisy_pairs_s),
            ("render stage, 1 process", b.serial_pairs_s, c.serial_pairs_s),
            (f"render stage, {self.workers} processes", b.parallel_pairs_s, c.parallel_pairs_s),
        ]
        lines = [
            f"rendering speed, {self.frames} stereo pairs {self.image_size}, "
            f"{self.renderer}, {self.machine}",
            "",
            f"| stereo pairs/s | previous ({b.antialiasing}, {b.generator} noise; baseline) "
            f"| current ({c.antialiasing}, {c.generator} noise) | speed-up |",
            "|---|---:|---:|---:|",
        ]
        lines += [f"| {n} | {old:.1f} | {new:.1f} | {new / old:.2f}× |" for n, old, new in rows]
        cpu = [
            ("clean pair", b.clean_cpu_ms, c.clean_cpu_ms),
            ("noisy pair (render + noise)", b.noisy_cpu_ms, c.noisy_cpu_ms),
        ]
        lines += [
            "",
            "| CPU ms per stereo pair | previous | current | ratio |",
            "|---|---:|---:|---:|",
        ]
        lines += [f"| {n} | {old:.2f} | {new:.2f} | {old / new:.2f}× |" for n, old, new in cpu]
        return "\n".join(lines)


def _pair_rates(sc: Scenario, states: list[SceneState]) -> tuple[str, list[float]]:
    """The renderer's name; the clean and noisy pairs/s of ``states`` in one process and
    their CPU ms per pair."""
    from capturekit.render.worker import STEREO_CAMERAS, init_worker, noisy_image, render_pair

    renderer = init_worker(sc)
    gl = str(renderer.ctx.info.get("GL_RENDERER", "unknown"))
    render_pair(0, states[0], False)  # warm-up
    t0, c0 = time.perf_counter(), time.process_time()
    for st in states:
        for cam in STEREO_CAMERAS:
            renderer.render_state(st, cam)
    t1, c1 = time.perf_counter(), time.process_time()
    for k, st in enumerate(states):
        for c in range(len(STEREO_CAMERAS)):
            noisy_image(renderer, sc, st, k, c)
    t2, c2 = time.perf_counter(), time.process_time()
    n = len(states)
    return gl, [n / (t1 - t0), n / (t2 - t1), 1e3 * (c1 - c0) / n, 1e3 * (c2 - c1) / n]


def bench_render(config: BenchRenderConfig) -> BenchRenderResult:
    """Stereo pairs per second of the scenario's rendering path and of the previous one
    (4× MSAA and numpy's noise, the baseline), interleaved in the same run: the pairs alone
    and the whole render stage with one process and with one per core."""
    from capturekit.core.config.scenario import Antialiasing, NoiseGenerator
    from capturekit.core.mission.vision_frames import scene_at, vision_rows
    from capturekit.stages.render import RenderImagesConfig, render_images
    from capturekit.stages.simulate import SimulateConfig, simulate

    sc = config.scenario
    # A run just long enough for the requested frames at the vision rate.
    duration = (config.frames - 1) / sc.vision.rate_hz
    sc = replace(sc, simulation=replace(sc.simulation, duration_s=max(duration, 0.25)))
    previous = replace(
        sc,
        render=replace(sc.render, antialiasing=Antialiasing.MSAA, msaa_samples=4),
        noise=replace(sc.noise, generator=NoiseGenerator.NUMPY),
    )
    paths = {"baseline": previous, "current": sc}
    workers = os.cpu_count() or 1
    # Per path: pairs/s (clean, noisy, stage 1 process, stage N processes), the best of the
    # repeats, and CPU ms per pair (clean, noisy), the least.
    rates = {name: [0.0] * 4 for name in paths}
    cpu = {name: [float("inf")] * 2 for name in paths}
    gl = "unknown"
    with tempfile.TemporaryDirectory() as tmp:
        runs = {name: Path(tmp) / name for name in paths}
        for name, path in paths.items():  # the same truth, simulated from each scenario
            sim = simulate(SimulateConfig(path, runs[name], quiet=True))
        states = [scene_at(sc, sim.truth, int(r)) for r in vision_rows(sc, sim.truth)]
        for _ in range(config.repeats):  # the paths interleaved
            for name, path in paths.items():
                gl, (clean, noisy, clean_ms, noisy_ms) = _pair_rates(path, states)
                rates[name][:2] = [max(rates[name][0], clean), max(rates[name][1], noisy)]
                cpu[name][:2] = [min(cpu[name][0], clean_ms), min(cpu[name][1], noisy_ms)]
            for name, path in paths.items():
                for slot, n in ((2, 1), (3, workers)):
                    res = render_images(RenderImagesConfig(path, runs[name], True, workers=n))
                    rates[name][slot] = max(rates[name][slot], res.pairs_per_s)
    made = {
        name: RenderPathRates(
            paths[name].render.antialiasing.value,
            paths[name].noise.generator.value,
            *rates[name],
            *cpu[name],
        )
        for name in paths
    }
    size = f"{sc.cameras.width_px}×{sc.cameras.height_px}"
    result = BenchRenderResult(
        machine(), gl, size, len(states), workers, made["baseline"], made["current"]
    )
    ensure_run_folder(config.out.parent)
    payload = {"benchmark": "render", **asdict(result), "versions": versions()}
    atomic_write_bytes(config.out, (json.dumps(payload, indent=2) + "\n").encode())
    return result
