"""Stage ``campaign-report``: a campaign folder's statistics as ``report.md`` and PNGs.

Success rate with a 95 % Wilson score interval (the Clopper–Pearson exact interval beside
it); histograms of the capture times, the tracking errors and the vision measurement
errors; every failed run with its parameters and the command that reruns it; the workers'
memory over their runs.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.campaign.commands import replay_command, rerun_command
from capturekit.core.campaign.statistics import (
    Proportion,
    clopper_pearson_interval,
    rss_slope_mb_per_run,
    wilson_interval,
)
from capturekit.errors import ArtifactError
from capturekit.io import catalog
from capturekit.io.atomic import atomic_write_bytes
from capturekit.io.campaign import CAMPAIGN_JSON, RERUNS_DIR, read_summary
from capturekit.report.campaign_figures import METRICS, histograms, memory_figure

REPORT_MD = catalog.CAMPAIGN_REPORT_MD.path
FIGURES = catalog.CAMPAIGN_FIGURES_DIR.path
CONFIDENCE = 0.95
MAX_FAILED_DETAIL = 50
"""Failed runs listed one by one (all are in the table); the rest are counted."""


@dataclass(frozen=True)
class CampaignReportConfig:
    out_dir: Path


@dataclass(frozen=True)
class CampaignReportResult:
    report_path: Path
    figures: tuple[Path, ...]
    runs: int
    errors: int
    success: Proportion  # Wilson, errors counted as not successful
    success_exact: Proportion  # Clopper–Pearson, the same counts
    rss_slope_mb_per_run: float  # the largest over workers, runs 2.. (>= 4 of them; NaN: none)


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _metric_table(frame: Any) -> list[str]:
    lines = [
        "| metric | unit | runs with a value | mean | median | 95th pct | max |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for _, column, label, unit in METRICS:
        v = np.asarray(frame[column], float) if column in frame else np.zeros(0)
        v = v[np.isfinite(v)]
        if v.size:
            stats = [v.mean(), np.median(v), np.percentile(v, 95), v.max()]
        else:
            stats = [float("nan")] * 4
        lines.append(
            f"| {label} (`{column}`) | {unit} | {v.size} | "
            + " | ".join(_fmt(float(s)) for s in stats)
            + " |"
        )
    return lines


def _overrides(row: Any) -> list[str]:
    return [*list(row["overrides"]), *list(row["drift_overrides"])]


def _reason(row: Any) -> str:
    if row.get("status") != "ok":
        return f"error: {row.get('error_type')}: {row.get('error_message')}"
    return str(row.get("failure_reason") or "not successful")


def _failed_lines(failed: Any, out: Path, params: list[str], campaign_file: Any) -> list[str]:
    """The report's failed runs: a table, and the commands that rerun them."""
    lines = ["## Failed runs", ""]
    if failed.empty:
        lines += ["None.", ""]
    else:
        header = ["run", "seed", "reason", *params]
        lines += [
            "| " + " | ".join(header) + " |",
            "|" + "---|" * len(header),
        ]
        for _, row in failed.iterrows():
            cells = [row["run_index"], row["seed"], _reason(row), *(_fmt(row[p]) for p in params)]
            lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
        lines += ["", "Rerun one exactly (into `reruns/`, compared with its recorded row):", ""]
        for _, row in failed.head(MAX_FAILED_DETAIL).iterrows():
            i = int(row["run_index"])
            cmd = rerun_command(out, i, campaign_file)
            lines += [f"- run {row['run_index']}: `{cmd}`"]
            replay = replay_command(out, _overrides(row), out / RERUNS_DIR / f"run-{i:05d}")
            note = (
                " (the same world; the chaser's calibration of the undrifted cameras is "
                "written by --rerun only)"
                if len(row["drift_overrides"])
                else ""
            )
            lines += [f"  - the closed loop alone: `{replay}`{note}"]
        if len(failed) > MAX_FAILED_DETAIL:
            lines.append(f"- … and {len(failed) - MAX_FAILED_DETAIL} more (see the table)")
        lines.append("")

    return lines


def _worker_lines(frame: Any, figures_dir: Path) -> tuple[list[str], list[float], list[Path]]:
    """The report's workers: memory per worker, its slope over the runs, and the figure."""
    lines = ["## Workers", ""]
    figs = []
    slopes = []
    have = frame.dropna(subset=["worker_rss_mb"])
    lines += [
        "| worker | runs | RSS after the first (MB) | after the last (MB) | slope, runs 2– (MB/run)"
        " | mean run wall (s) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for worker, rows in have.groupby("worker"):
        rows = rows.sort_values("worker_run_number")
        later = rows[rows["worker_run_number"] >= 2]  # the first run loads the libraries
        slope = rss_slope_mb_per_run(later["worker_run_number"], later["worker_rss_mb"])
        if len(later) >= 4:
            slopes.append(slope)
        lines.append(
            f"| {worker} | {len(rows)} | {_fmt(float(rows['worker_rss_mb'].iloc[0]))} | "
            f"{_fmt(float(rows['worker_rss_mb'].iloc[-1]))} | {_fmt(slope, 3)} | "
            f"{_fmt(float(rows['run_wall_time_s'].mean()), 3)} |"
        )
    if not have.empty:
        path = figures_dir / "campaign_memory.png"
        memory_figure(have, path)
        figs.append(path)
        lines += ["", f"![worker memory]({FIGURES}/{path.name})", ""]
    return lines, slopes, figs


def campaign_report(config: CampaignReportConfig) -> CampaignReportResult:
    """Write ``DIR/report.md`` and ``DIR/figures/campaign_*.png`` from the summary parts."""
    out = config.out_dir
    record_path = out / CAMPAIGN_JSON
    try:
        record = json.loads(record_path.read_text())
    except FileNotFoundError:
        raise ArtifactError(f"{record_path}: not found (not a campaign folder)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{record_path}: unreadable ({exc})") from None
    frame = read_summary(out)
    n = len(frame)
    ok = frame["status"] == "ok"
    success = (frame["success"] == True) & ok  # noqa: E712  (nullable column)
    k, errors = int(success.sum()), int((~ok).sum())
    wilson = wilson_interval(k, n, CONFIDENCE)
    exact = clopper_pearson_interval(k, n, CONFIDENCE)
    completed = wilson_interval(k, int(ok.sum()), CONFIDENCE)
    params = [c for c in frame.columns if c.startswith("param.")]
    figures_dir = out / FIGURES
    figures_dir.mkdir(parents=True, exist_ok=True)
    figs = []
    lines = [
        f"# Campaign {record.get('name')}: {n} runs",
        "",
        f"- campaign file: `{record.get('campaign_file')}` (copy: `campaign.toml`)",
        f"- base scenario: `{record.get('base_scenario_file')}` (copy: `base_scenario.toml`)",
        f"- seed: {record.get('spec', {}).get('campaign', {}).get('seed')}; "
        f"extra overrides: {record.get('extra_overrides') or 'none'}",
    ]
    lines += [
        "",
        "## Success",
        "",
        f"**{k} of {n} runs successful: {100 * wilson.rate:.1f} %, 95 % Wilson score interval "
        f"[{100 * wilson.low:.1f} %, {100 * wilson.high:.1f} %]** (Clopper–Pearson exact: "
        f"[{100 * exact.low:.1f} %, {100 * exact.high:.1f} %]).",
        "",
        f"Runs that raised an error (no mission outcome): {errors}, counted above as not "
        "successful."
        + (
            f" Over the {int(ok.sum())} runs that completed: {100 * completed.rate:.1f} % "
            f"[{100 * completed.low:.1f} %, {100 * completed.high:.1f} %] (Wilson)."
            if errors
            else ""
        ),
        "",
        "## Distributions",
        "",
        *_metric_table(frame),
        "",
    ]
    for group, title in (
        ("capture_time", "capture times"),
        ("tracking_error", "tracking errors"),
        ("measurement_error", "vision measurement errors"),
    ):
        path = figures_dir / f"campaign_{group}.png"
        note = "" if histograms(frame, group, path, title) else " (no run has these figures)"
        lines += [f"![{title}]({FIGURES}/{path.name}){note}", ""]
        figs.append(path)

    lines += _failed_lines(frame[~success], out, params, record.get("campaign_file"))
    worker_lines, slopes, memory = _worker_lines(frame, figures_dir)
    lines += worker_lines
    figs += memory
    report = out / REPORT_MD
    atomic_write_bytes(report, ("\n".join(lines) + "\n").encode())
    return CampaignReportResult(
        report,
        tuple(figs),
        n,
        errors,
        wilson,
        exact,
        max(slopes) if slopes else float("nan"),
    )
