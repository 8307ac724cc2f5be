"""``capturekit campaign``, ``campaign-report`` and ``bench campaign``: Monte Carlo campaigns.

Registered on the CLI's ``main`` and ``bench`` groups when ``capturekit.cli`` is imported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from capturekit.cli import _logging, main
from capturekit.cli.bench import bench, bench_out_option
from capturekit.io import catalog


def _campaign_summary(result: Any) -> str:
    info = result.executor
    return (
        f"campaign: {result.planned} runs planned, {result.skipped} finished before, "
        f"{result.ran} run ({result.ok} ok, {result.errors} with an error) on {info.kind} "
        f"with {info.workers} worker(s) in {result.runs_wall_s:.1f} s "
        f"(+{info.startup_s:.1f} s start-up) -> {catalog.SUMMARY_DIR.under(result.out_dir)}"
    )


@main.command("campaign")
@click.argument("campaign_file", type=click.Path(path_type=Path, dir_okay=False))
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(path_type=Path, file_okay=False),
    help="Campaign folder: plan, summary parts, run folders, report.",
)
@click.option(
    "--runs", type=click.IntRange(min=1), default=None, help="Runs (default: the file's)."
)
@click.option(
    "--executor",
    type=click.Choice(["local", "dask"]),
    default="local",
    show_default=True,
    help="local: this process or a pool of processes; dask: dask.distributed.",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    default=None,
    help="Existing Dask scheduler (e.g. tcp://host:8786); default: a LocalCluster.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Worker processes (default: 1 for local, one per CPU core for a LocalCluster).",
)
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Scenario override for every run (part of the campaign's identity). Repeatable.",
)
@click.option(
    "--rerun",
    type=click.IntRange(min=0),
    default=None,
    metavar="INDEX",
    help="Run this one run again into DIR/reruns/ and compare it with its recorded row.",
)
@click.option(
    "--run-timeout",
    "run_timeout_s",
    type=click.FloatRange(min=0.0),
    default=None,
    metavar="SECONDS",
    help="Wall-clock limit of one run, recorded as status timeout (default: 120 s + 20 s "
    "per simulated second; 0: none).",
)
@click.option("--retry-errors", is_flag=True, help="Run again the runs recorded with an error.")
@click.option("--no-report", is_flag=True, help="Do not write DIR/report.md at the end.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar, warnings only.")
def campaign_command(
    campaign_file: Path,
    out_dir: Path,
    runs: int | None,
    executor: str,
    scheduler: str | None,
    workers: int | None,
    overrides: tuple[str, ...],
    rerun: int | None,
    run_timeout_s: float | None,
    retry_errors: bool,
    no_report: bool,
    quiet: bool,
) -> None:
    """Monte Carlo campaign: dispersed runs of the mission, resumable, with statistics."""
    import os

    from capturekit.core.campaign.spec import Executor

    _logging(quiet)
    if rerun is not None:
        from capturekit.stages.campaign import RerunConfig
        from capturekit.stages.campaign import rerun as run_rerun

        res = run_rerun(RerunConfig(campaign_file, out_dir, rerun, overrides, quiet))
        verdict = {
            None: "no recorded row to compare with",
            True: "identical to the recorded run",
            False: "DIFFERS from the recorded run in " + ", ".join(res.differences),
        }[res.identical]
        click.echo(f"rerun {rerun}: status {res.row['status']}, {verdict} -> {res.run_dir}")
        click.echo(f"equivalent: {res.command}")
        return
    from capturekit.stages.campaign import CampaignConfig
    from capturekit.stages.campaign import campaign as run_campaign

    kind = Executor(executor)
    if workers is None:
        workers = (os.cpu_count() or 1) if kind is Executor.DASK and not scheduler else 1
    config = CampaignConfig(
        campaign_file,
        out_dir,
        runs,
        kind,
        workers,
        scheduler,
        overrides,
        retry_errors,
        not no_report,
        quiet,
        run_timeout_s,
    )
    result = run_campaign(config)
    click.echo(_campaign_summary(result))
    if result.report is not None:
        click.echo(_success_line(result.report))


def _success_line(rep: Any) -> str:
    w, e = rep.success, rep.success_exact
    return (
        f"success: {w.successes}/{w.trials} = {100 * w.rate:.1f} %, 95 % Wilson "
        f"[{100 * w.low:.1f}, {100 * w.high:.1f}] % (Clopper–Pearson [{100 * e.low:.1f}, "
        f"{100 * e.high:.1f}] %), {rep.errors} with an error -> {rep.report_path}"
    )


@main.command("campaign-report")
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("--quiet", "-q", is_flag=True, help="Warnings only.")
def campaign_report_command(out_dir: Path, quiet: bool) -> None:
    """Success rate with its interval, distributions, failed runs: DIR/report.md + PNGs."""
    from capturekit.stages.campaign_report import CampaignReportConfig, campaign_report

    _logging(quiet)
    click.echo(_success_line(campaign_report(CampaignReportConfig(out_dir))))


@bench.command("campaign")
@click.option(
    "--campaign",
    "campaign_file",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Campaign file (default: pipelines/paper2010-campaign.toml).",
)
@click.option("--runs", type=click.IntRange(min=2), default=32, show_default=True)
@click.option("--workers", type=click.IntRange(min=2), default=2, show_default=True)
@click.option(
    "--repeats",
    type=click.IntRange(min=1),
    default=2,
    show_default=True,
    help="Alternating repeats of the 1- and K-worker campaigns (the fastest counts).",
)
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Scenario override for every run, e.g. simulation.duration_s=30. Repeatable.",
)
@bench_out_option(catalog.BENCH_CAMPAIGN_JSON)
@click.option("--quiet", "-q", is_flag=True, help="No progress bar, warnings only.")
def bench_campaign_command(
    campaign_file: Path | None,
    runs: int,
    workers: int,
    repeats: int,
    overrides: tuple[str, ...],
    out: Path,
    quiet: bool,
) -> None:
    """Campaign speed-up of K Dask workers over 1, identical results, flat worker memory."""
    from capturekit.stages.bench_campaign import BenchCampaignConfig, bench_campaign

    _logging(quiet)
    result = bench_campaign(
        BenchCampaignConfig(campaign_file, out, runs, workers, overrides, quiet, repeats)
    )
    click.echo(result.markdown())
