"""Two runs side by side: events (CP&C against separated when the runs differ by their
planner), tracking and measurement error tables, overlaid figures (``build_compare``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.report import figures as figs
from capturekit.report.folder import ReportFiles
from capturekit.report.metrics import (
    TARGETS,
    CaptureMetrics,
    MeasurementErrors,
    TrackingErrors,
    capture_metrics,
    initial_state,
    measurement_errors,
    tracking_errors,
)
from capturekit.report.page import Page
from capturekit.report.run_data import RunData, desired_pose
from capturekit.report.tables import (
    Table,
    capture_table,
    events_table,
    measurement_error_table,
    tracking_error_table,
)


def run_labels(a: Path, b: Path) -> tuple[str, str]:
    """Labels of two runs in a comparison: their folder names, with the parent folder
    where the names are the same, else A and B."""
    if a.name != b.name:
        return a.name, b.name
    la, lb = f"{a.parent.name}/{a.name}", f"{b.parent.name}/{b.name}"
    return (la, lb) if la != lb else ("A", "B")


def _runs_table(runs: Sequence[RunData]) -> Table:
    rows = []
    for r in runs:
        sc = r.scenario
        rows.append(
            (
                r.label,
                str(r.run_dir),
                sc.scenario.name if sc else r.manifest.get("scenario"),
                (sc.digest() if sc else str(r.manifest.get("scenario_sha256", "")))[:12],
                sc.seed if sc else r.manifest.get("seed"),
                r.algorithm or None,
                r.events.planner.value if r.events and r.events.planner else None,
                r.closed_loop is not None,
            )
        )
    return Table(
        "runs",
        "The runs",
        (
            "run",
            "folder",
            "scenario",
            "scenario SHA-256",
            "seed",
            "vision algorithm",
            "planner",
            "closed loop",
        ),
        tuple(rows),
    )


def _initial_errors_table(runs: Sequence[RunData], published: Mapping[str, Any]) -> Table | None:
    have = [
        (r.label, initial_state(r.measurements, r.frames)) for r in runs if r.frames is not None
    ]
    if not have:
        return None
    rows = []
    for prefix, label in TARGETS:
        paper = [
            *published["initial_error"][f"{prefix}_position"],
            *published["initial_error"][f"{prefix}_attitude_deg"],
        ]
        for k, axis in enumerate(("x", "y", "z", "ψ1", "ψ2", "ψ3")):
            cells = []
            for _, init in have:
                truth, meas = init[prefix]
                v = float(truth[k] - meas[k])
                cells.append(None if np.isnan(v) else v)
            rows.append((label, axis, "m" if k < 3 else "°", float(paper[k]), *cells))
    return Table(
        "initial_errors",
        "Initial-state errors, truth − measured (Eqs. 36–37)",
        ("frame", "axis", "unit", "paper", *(label for label, _ in have)),
        tuple(rows),
    )


def _events_section(
    page: Page, out: ReportFiles, runs: Sequence[RunData], published: Mapping[str, Any]
) -> None:
    s = page.section("Events and the capture")
    if any(ev is not None for ev in [r.events for r in runs]):
        out.table(s, events_table([(r.label, r.events) for r in runs], published))
    else:
        s.text("Neither run has events.json: the closed loop was not run.")
    with_cl = [r for r in runs if r.closed_loop is not None]
    cl = [(r.label, r.closed_loop) for r in runs if r.closed_loop is not None]
    ev = [r.events_dict for r in with_cl]
    if cl:
        metrics: list[tuple[str, CaptureMetrics]] = [
            (label, capture_metrics(c, e)) for (label, c), e in zip(cl, ev, strict=True)
        ]
        out.table(s, capture_table(metrics))


def _closed_loop_section(
    page: Page, out: ReportFiles, runs: Sequence[RunData], published: Mapping[str, Any]
) -> None:
    with_cl = [r for r in runs if r.closed_loop is not None]
    cl = [(r.label, r.closed_loop) for r in runs if r.closed_loop is not None]
    ev = [r.events_dict for r in with_cl]
    s = page.section("Closed loop (Figs. 16–19)")
    if cl:
        tracking: list[tuple[str, TrackingErrors]] = [(lab, tracking_errors(c)) for lab, c in cl]
        out.table(s, tracking_error_table(tracking, published))
        s.image(
            out.figure("fig17_tracking_errors", figs.tracking_errors(tracking, published, ev)),
            "Tracking error norms of both runs, with the paper's bounds.",
        )
        s.image(
            out.figure("fig16_pose_tracking", figs.pose_tracking(cl, ev)),
            "R1→R2: truth (solid) and estimate (dashed) of both runs.",
        )
        s.image(
            out.figure("fig18_joint_angles", figs.joint_angles(cl, ev)),
            "Joint angles of both runs.",
        )
        s.image(
            out.figure("fig19_ee_capture", figs.ee_capture_pose(cl, ev)),
            "End-effector pose relative to the capture frame, norms.",
        )
        if all("propellant_kg" in c for _, c in cl):
            s.image(out.figure("propellant", figs.propellant(cl, ev)), "Propellant used.")
    if len(with_cl) < 2:
        missing = ", ".join(r.label for r in runs if r.closed_loop is None)
        s.text(f"The closed loop was not run in {missing}.")


def _vision_section(
    page: Page, out: ReportFiles, runs: Sequence[RunData], published: Mapping[str, Any]
) -> None:
    s = page.section("Vision measurements")
    t = _initial_errors_table(runs, published)
    if t is not None:
        out.table(s, t)
    meas: list[tuple[str, MeasurementErrors]] = [
        (r.label, measurement_errors(r.measurements, r.frames, r.algorithm))
        for r in runs
        if r.measurements is not None and r.frames is not None
    ]
    if meas:
        out.table(s, measurement_error_table(meas))
        if all(m.ok for _, m in meas):
            s.image(
                out.figure("measurement_errors", figs.measurement_errors(meas)),
                "Measurement error norms of both runs.",
            )
    else:
        s.text("Neither run has measurements.parquet.")


def build_compare(runs: Sequence[RunData], published: Mapping[str, Any], out: ReportFiles) -> Page:
    """The page comparing two runs, its figures and tables written into ``out``."""
    a, b = runs
    page = Page(
        f"capturekit comparison: {a.label} against {b.label}",
        f"`{a.run_dir}` against `{b.run_dir}`. Regenerate with "
        f"`capturekit report --compare {a.run_dir} {b.run_dir}`.",
    )
    out.table(page.section("The runs"), _runs_table(runs))
    _events_section(page, out, runs, published)
    _closed_loop_section(page, out, runs, published)

    s = page.section("Ground-truth approach")
    truths = [(r.label, r.truth) for r in runs if r.truth is not None]
    if truths:
        s.image(
            out.figure("approach_truth", figs.approach(truths, desired_pose(a.scenario))),
            "R1→R2 of both ground-truth runs (truth.parquet).",
        )
    _vision_section(page, out, runs, published)
    return page
