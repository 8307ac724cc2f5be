"""The campaign report's figures: histograms of the summary's metrics, worker memory."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.io.atomic import atomic_write_bytes

METRICS: tuple[tuple[str, str, str, str], ...] = (
    # (figure, column, label, unit)
    ("capture_time", "reached_desired_pose_truth_s", "desired pose reached (truth)", "s"),
    ("capture_time", "reached_desired_pose_s", "desired pose reached (estimate)", "s"),
    ("capture_time", "captured_s", "target grasped", "s"),
    ("tracking_error", "tracking.overall.position_max_m", "tracking error, max", "m"),
    ("tracking_error", "tracking.overall.attitude_max_deg", "tracking error, max", "deg"),
    ("tracking_error", "tracking.within_2m.position_max_m", "tracking error within 2 m, max", "m"),
    (
        "tracking_error",
        "tracking.within_2m.attitude_max_deg",
        "tracking error within 2 m, max",
        "deg",
    ),
    ("measurement_error", "measurement_error.position_rms_m", "measurement error, RMS", "m"),
    ("measurement_error", "measurement_error.attitude_rms_deg", "measurement error, RMS", "deg"),
    ("measurement_error", "measurement_error.position_max_m", "measurement error, max", "m"),
    ("measurement_error", "measurement_error.attitude_max_deg", "measurement error, max", "deg"),
)


def _save(fig: Any, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())


def histograms(frame: Any, group: str, path: Path, title: str) -> bool:
    """One figure of histograms of a metric group (``METRICS``) at ``path``; whether any
    run has a value to draw."""
    from matplotlib.figure import Figure

    metrics = [m for m in METRICS if m[0] == group]
    fig = Figure(figsize=(4.2 * len(metrics), 3.4), dpi=100, layout="constrained")
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    finite_any = False
    for ax, (_, column, label, unit) in zip(axes, metrics, strict=True):
        values = np.asarray(frame[column], float) if column in frame else np.zeros(0)
        values = values[np.isfinite(values)]
        ax.set_title(f"{label}", fontsize=9)
        ax.set_xlabel(unit)
        if values.size:
            finite_any = True
            ax.hist(values, bins=min(30, max(5, int(np.sqrt(values.size)) * 2)), color="#4c72b0")
            ax.set_ylabel("runs")
        else:
            ax.text(0.5, 0.5, "no values", ha="center", va="center", transform=ax.transAxes)
            ax.set_yticks([])
    fig.suptitle(title, fontsize=10)
    _save(fig, path)
    return finite_any


def memory_figure(frame: Any, path: Path) -> None:
    """RSS of each worker process after each of its runs."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 3.6), dpi=100, layout="constrained")
    ax = fig.subplots()
    for worker, rows in frame.groupby("worker"):
        rows = rows.sort_values("worker_run_number")
        ax.plot(rows["worker_run_number"], rows["worker_rss_mb"], ".-", label=str(worker))
    ax.set_xlabel("runs done by the worker process")
    ax.set_ylabel("RSS after the run (MB)")
    ax.set_title("worker memory", fontsize=10)
    if frame["worker"].nunique() <= 8:
        ax.legend(fontsize=7)
    _save(fig, path)
