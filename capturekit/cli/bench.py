"""``capturekit bench …``: the benchmarks (sim, replay, render, capture, plan, vision).

Registered on the CLI's ``main`` group when ``capturekit.cli`` is imported; ``bench
campaign`` is in ``capturekit.cli.campaign``.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import TYPE_CHECKING

import click

from capturekit.cli import F, _Group, main, stage_command
from capturekit.io import catalog

if TYPE_CHECKING:
    from collections.abc import Callable

    from capturekit.core.config.scenario import Scenario
    from capturekit.io.catalog import Artifact


@main.group(cls=_Group)
def bench() -> None:
    """Benchmarks, measured as ratios against a baseline in the same run."""


def bench_out_option(artifact: Artifact, help_text: str = "JSON result file.") -> Callable[[F], F]:
    """``--out``: a benchmark's JSON result file, by default its catalog path in data/bench."""
    return click.option(
        "--out",
        type=click.Path(path_type=Path, dir_okay=False),
        default=catalog.BENCH_DIR / artifact.path,
        show_default=True,
        help=help_text,
    )


@stage_command(
    bench,
    "sim",
    run_folder=False,
    extra_overrides=lambda o: (f"simulation.duration_s={o['duration']}",) if o["duration"] else (),
)
@click.option(
    "--duration",
    type=click.FloatRange(min=0.1),
    default=None,
    help="Simulated seconds (default: the scenario's).",
)
@bench_out_option(catalog.BENCH_SIM_JSON)
def bench_sim(scenario: Scenario, quiet: bool, duration: float | None, out: Path) -> None:
    """Simulation speed of the 200 Hz ground-truth run (simulated s per wall s)."""
    from capturekit.stages.bench import BenchSimConfig
    from capturekit.stages.bench import bench_sim as run_bench

    click.echo(run_bench(BenchSimConfig(scenario, out)).markdown())


@stage_command(bench, "replay", run_folder=False)
@click.option("--algorithm", default="subpixel", show_default=True, help="Vision algorithm.")
@bench_out_option(
    catalog.BENCH_REPLAY_JSON, "JSON result file (the Markdown table is written beside it)."
)
def bench_replay(scenario: Scenario, quiet: bool, algorithm: str, out: Path) -> None:
    """Closed-loop speed against the ground-truth loop; latency compensation on and off."""
    from capturekit.stages.bench_replay import BenchReplayConfig
    from capturekit.stages.bench_replay import bench_replay as run_bench

    click.echo(run_bench(BenchReplayConfig(scenario, out, algorithm, quiet)).markdown())


@stage_command(bench, "render", run_folder=False)
@click.option(
    "--frames",
    type=click.IntRange(min=2),
    default=240,
    show_default=True,
    help="Stereo pairs to render.",
)
@bench_out_option(catalog.BENCH_RENDER_JSON)
def bench_render(scenario: Scenario, quiet: bool, frames: int, out: Path) -> None:
    """Rendering speed: stereo pairs per second, noise included."""
    from capturekit.stages.bench import BenchRenderConfig
    from capturekit.stages.bench import bench_render as run_bench

    click.echo(run_bench(BenchRenderConfig(scenario, out, frames)).markdown())


@stage_command(bench, "capture", run_folder=False)
@bench_out_option(catalog.BENCH_CAPTURE_JSON)
def bench_capture(scenario: Scenario, quiet: bool, out: Path) -> None:
    """Capture study: CP&C against separated, spinning and tumbling targets (ideal
    navigation, from the desired rendezvous pose)."""
    from capturekit.stages.capture_study import CaptureStudyConfig, capture_study

    click.echo(capture_study(CaptureStudyConfig(scenario, out)).markdown())


@stage_command(bench, "plan", run_folder=False)
@click.option(
    "--attempts",
    type=click.IntRange(min=1),
    default=8,
    show_default=True,
    help="Planning attempts near the rendezvous pose (seeded).",
)
@click.option(
    "--repeats",
    type=click.IntRange(min=1),
    default=2,
    show_default=True,
    help="Timings of each attempt and search (the fastest counts).",
)
@click.option("--seed", type=int, default=2010, show_default=True)
@bench_out_option(catalog.BENCH_PLAN_JSON)
def bench_plan(
    scenario: Scenario, quiet: bool, attempts: int, repeats: int, seed: int, out: Path
) -> None:
    """Reach planning per attempt: the screened search against the reference search."""
    from capturekit.stages.bench_plan import BenchPlanConfig
    from capturekit.stages.bench_plan import bench_plan as run_bench

    click.echo(run_bench(BenchPlanConfig(scenario, out, attempts, repeats, seed)).markdown())


@stage_command(bench, "vision")
@click.option(
    "--algorithm",
    "algorithms",
    multiple=True,
    metavar="NAME",
    help="Algorithms to compare (repeatable; default: every registered one).",
)
@click.option(
    "--initial-seeds",
    type=click.IntRange(min=0),
    default=100,
    show_default=True,
    help="Noise draws of the initial-state study (Eqs. 32–37); 0 skips it.",
)
@click.option(
    "--sweep",
    "sweep",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Random viewpoints of the viewpoint sweep (bench/sweep.md); 0 skips it.",
)
@click.option("--sweep-seed", type=int, default=2010, show_default=True)
def bench_vision(
    scenario: Scenario,
    quiet: bool,
    run_dir: Path,
    algorithms: tuple[str, ...],
    initial_seeds: int,
    sweep: int,
    sweep_seed: int,
) -> None:
    """Every algorithm on the run's recorded images: accuracy and speed, side by side."""
    from capturekit.stages.bench_vision import BenchVisionConfig
    from capturekit.stages.bench_vision import bench_vision as run_bench

    result = run_bench(
        BenchVisionConfig(scenario, run_dir, algorithms, initial_seeds, quiet, sweep, sweep_seed)
    )
    for path in result.paths:
        if path.suffix == ".md":
            click.echo(path.read_text())


@stage_command(bench, "features", run_folder=False)
@click.option(
    "--algorithm",
    "algorithms",
    multiple=True,
    metavar="NAME",
    help="Feature algorithms (repeatable; default: every one that measures a feature).",
)
@click.option(
    "--per-bin",
    type=click.IntRange(min=1),
    default=20,
    show_default=True,
    help="Viewpoints per range bin (1.5–2–3–4–5–6 m, or --ranges).",
)
@click.option(
    "--ranges",
    default="",
    metavar="R0,R1,...",
    help="Range bins' edges in m (default 1.5,2,3,4,5,6; body_contour: e.g. 3,5,7.5,10,12.5,15).",
)
@click.option("--seed", type=int, default=2010, show_default=True, help="Viewpoints' seed.")
@click.option(
    "--track-frames",
    type=click.IntRange(min=2),
    default=12,
    show_default=True,
    help="Frames of each tracked sequence (two per range bin).",
)
@click.option(
    "--all-features",
    is_flag=True,
    help="The shipped feature scenarios too (PAF ring, nozzle, boom), in the same run.",
)
@bench_out_option(
    catalog.BENCH_FEATURES_JSON,
    "JSON result file (the Markdown and CSV tables and the figures' folder beside it).",
)
def bench_features(
    scenario: Scenario,
    quiet: bool,
    algorithms: tuple[str, ...],
    per_bin: int,
    seed: int,
    track_frames: int,
    all_features: bool,
    ranges: str,
    out: Path,
) -> None:
    """The feature algorithms (a PAF ring's ``ring`` …) on rendered viewpoints of the
    scenario's features: recognition, wrong poses, errors and speed per range bin
    (e.g. --scenario pipelines/paf-ring.toml)."""
    from capturekit.stages.bench_features import BenchFeaturesConfig
    from capturekit.stages.bench_features import bench_features as run_bench

    try:
        bins = tuple(float(x) for x in ranges.split(",")) if ranges else ()
    except ValueError:
        raise click.BadParameter(f"expected comma-separated metres, got {ranges!r}") from None
    if bins and (len(bins) < 2 or any(b <= a for a, b in itertools.pairwise(bins)) or bins[0] <= 0):
        raise click.BadParameter(f"expected at least two increasing ranges > 0, got {ranges!r}")
    config = BenchFeaturesConfig(
        scenario,
        out,
        algorithms,
        per_bin,
        seed,
        track_frames=track_frames,
        quiet=quiet,
        all_features=all_features,
        range_bins_m=bins,
    )
    click.echo(run_bench(config).markdown())
