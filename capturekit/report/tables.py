"""The report's tables: built from figures of merit, written as Markdown, CSV and HTML."""

from __future__ import annotations

import csv
import html
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from capturekit.core.mission.events import MissionEvents
from capturekit.report.metrics import (
    AXIS_LABELS,
    TARGETS,
    CaptureMetrics,
    MeasurementErrors,
    TrackingErrors,
)

Cell = str | int | float | bool | None


@dataclass(frozen=True)
class Table:
    """A titled table; cells keep their values (CSV has them in full precision), the
    Markdown and HTML show floats with ``digits`` decimals."""

    name: str  # file stem of the CSV
    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]
    note: str = ""
    digits: int = 4

    def __post_init__(self) -> None:
        for row in self.rows:
            if len(row) != len(self.columns):
                raise ValueError(f"table {self.name}: row {row!r} has {len(row)} cells")

    def column(self, name: str) -> list[Cell]:
        k = self.columns.index(name)
        return [row[k] for row in self.rows]

    def row(self, *key: Cell) -> tuple[Cell, ...]:
        """The first row whose leading cells are ``key``."""
        for row in self.rows:
            if row[: len(key)] == key:
                return row
        raise KeyError(key)

    def text(self, value: Cell) -> str:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return "—"
        if isinstance(value, bool):
            return "yes" if value else "no"
        if isinstance(value, float):
            return f"{value:.{self.digits}f}"
        return str(value)

    def markdown(self) -> str:
        def line(cells: Sequence[str]) -> str:
            return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

        def number(v: Cell) -> bool:
            return isinstance(v, (int, float)) and not isinstance(v, bool)

        numeric = [
            any(number(r[k]) for r in self.rows)
            and all(number(r[k]) or r[k] is None for r in self.rows)
            for k in range(len(self.columns))
        ]
        out = [line(self.columns), "|" + "|".join("---:" if n else "---" for n in numeric) + "|"]
        out += [line([self.text(v) for v in row]) for row in self.rows]
        return "\n".join(out) + "\n"

    def csv_text(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.columns)
        for row in self.rows:
            w.writerow(["" if v is None else repr(v) if isinstance(v, float) else v for v in row])
        return buf.getvalue()

    def html(self) -> str:
        head = "".join(f"<th>{html.escape(c)}</th>" for c in self.columns)
        body = []
        for row in self.rows:
            cells = "".join(
                f'<td class="num">{html.escape(self.text(v))}</td>'
                if isinstance(v, (int, float)) and not isinstance(v, bool)
                else f"<td>{html.escape(self.text(v))}</td>"
                for v in row
            )
            body.append(f"<tr>{cells}</tr>")
        return (
            f'<table id="{html.escape(self.name)}"><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(body)}</tbody></table>"
        )


def _f(value: Any) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(v) else v


UNITS = ("m", "m", "m", "°", "°", "°")


def initial_state_table(
    published: Mapping[str, Any],
    ours: Mapping[str, tuple[np.ndarray, np.ndarray]],
    algorithm: str,
    draws: Mapping[str, tuple[int, Mapping[str, np.ndarray]]] | None = None,
) -> Table:
    """Eqs. 32–37: the true and the single-frame measured R1→R2 and R1→Cap at t = 0, and
    their errors (truth − measured, the paper's sign), ours beside the paper's; with the
    RMS error over independent noise draws of the initial image (``bench vision``) where
    given: ``draws[algorithm] = (n, {prefix: rms (6,)})``."""
    draws = draws or {}
    columns = [
        "frame",
        "axis",
        "unit",
        "truth (paper, Eqs. 32–33)",
        "truth (ours)",
        "measured (paper, Eqs. 34–35)",
        f"measured (ours, {algorithm}, frame 0)",
        "truth − measured (paper, Eqs. 36–37)",
        "truth − measured (ours)",
    ]
    columns += [f"RMS error, {name}, {n} draws" for name, (n, _) in draws.items()]
    rows = []
    for prefix, label in TARGETS:
        p_truth = [
            *published["initial_truth"][f"{prefix}_position"],
            *published["initial_truth"][f"{prefix}_attitude_deg"],
        ]
        p_meas = [
            *published["initial_measured"][f"{prefix}_position"],
            *published["initial_measured"][f"{prefix}_attitude_deg"],
        ]
        p_err = [
            *published["initial_error"][f"{prefix}_position"],
            *published["initial_error"][f"{prefix}_attitude_deg"],
        ]
        truth, measured = ours[prefix]
        for k, axis in enumerate(AXIS_LABELS):
            row: list[Cell] = [
                label,
                axis,
                UNITS[k],
                float(p_truth[k]),
                float(truth[k]),
                float(p_meas[k]),
                _f(measured[k]),
                float(p_err[k]),
                _f(truth[k] - measured[k]),
            ]
            row += [_f(rms[prefix][k]) for _, rms in draws.values()]
            rows.append(tuple(row))
    return Table(
        "initial_state",
        "The initial state, Eqs. 32–37",
        tuple(columns),
        tuple(rows),
        note=(
            "R1→R2 is Σ_R2 in Σ_R1 and R1→Cap is Σ_Cap in Σ_R1: positions in m, attitudes as "
            "the paper's Z-Y-X Euler angles in degrees. The paper's measurement is one "
            "image pair; ours is frame 0 of this run (t = 0). Errors are truth − measured, "
            "as the paper prints them. The RMS columns are over independent noise draws of "
            "the same initial image (bench vision's initial-state study)."
        ),
    )


def measurement_error_table(runs: Sequence[tuple[str, MeasurementErrors]]) -> Table:
    """Measured − true over a run's recorded frames: mean, RMS, 95th percentile, max |e|."""
    several = len(runs) > 1
    columns = [*(["run"] if several else []), "frame", "statistic", "frames ok"]
    columns += [f"{a} ({'mm' if k < 3 else '°'})" for k, a in enumerate(AXIS_LABELS)]
    scale = np.array([1000.0, 1000.0, 1000.0, 1.0, 1.0, 1.0])
    rows = []
    for label, m in runs:
        for prefix, name in TARGETS:
            s = m.summary(prefix)
            for stat, values in (
                ("mean", s.mean),
                ("RMS", s.rms),
                ("95th percentile |e|", s.p95),
                ("max |e|", m.max_abs(prefix)),
            ):
                cells = [_f(v) for v in np.asarray(values) * scale]
                rows.append(
                    (*([label] if several else []), name, stat, f"{m.ok}/{m.frames}", *cells)
                )
    algorithms = sorted({m.algorithm for _, m in runs if m.algorithm})
    return Table(
        "measurement_errors",
        "Measurement errors over the recorded approach",
        tuple(columns),
        tuple(rows),
        note=(
            f"The vision stage ({', '.join(algorithms) or 'measure'}) on every recorded "
            "stereo pair, measured − true at the image time, over the frames measured ok; "
            "positions in mm, Z-Y-X Euler angles in degrees."
        ),
        digits=2,
    )


def tracking_error_table(
    runs: Sequence[tuple[str, TrackingErrors]], published: Mapping[str, Any]
) -> Table:
    """Navigation estimate − truth of R1→R2, overall and closer than the paper's 2 m."""
    cl = published["closed_loop"]
    within = float(cl["within_distance_m"])
    columns = (
        "region",
        "run",
        "samples",
        "position max (m)",
        "position RMS (m)",
        "largest component (m)",
        "attitude max (°)",
        "attitude RMS (°)",
        "largest component (°)",
    )
    rows: list[tuple[Cell, ...]] = []
    for region, limit, p_bound, a_bound in (
        (
            "approach",
            None,
            cl["tracking_error_position_max"],
            cl["tracking_error_attitude_max_deg"],
        ),
        (
            f"closer than {within:g} m",
            within,
            cl["tracking_error_position_max_within_2m"],
            cl["tracking_error_attitude_max_within_2m_deg"],
        ),
    ):
        rows.append(
            (region, "paper (bound)", None, None, None, float(p_bound), None, None, float(a_bound))
        )
        for label, errors in runs:
            s = errors.region(limit).stats()
            rows.append(
                (
                    region,
                    label,
                    int(s["samples"]),
                    s["position_max_m"],
                    s["position_rms_m"],
                    s["position_axis_max_m"],
                    s["attitude_max_deg"],
                    s["attitude_rms_deg"],
                    s["attitude_axis_max_deg"],
                )
            )
    return Table(
        "tracking_errors",
        "Tracking errors (Fig. 17)",
        columns,
        tuple(rows),
        note=(
            "Navigation estimate − truth of R1→R2 over the approach (from its start, the "
            "filter converged, to the capture's start; the figure shows the whole run): norms "
            "of the position error and of the attitude error's rotation vector, and the "
            "largest single component. The paper states its errors stay below "
            f"{cl['tracking_error_position_max']:g} m and "
            f"{cl['tracking_error_attitude_max_deg']:g}° (below "
            f"{cl['tracking_error_position_max_within_2m']:g} m and "
            f"{cl['tracking_error_attitude_max_within_2m_deg']:g}° when the distance is "
            f"smaller than {within:g} m): bounds "
            "on the components in its Fig. 17."
        ),
    )


# (events.json key, row label, key in published [closed_loop] or None)
EVENT_ROWS: tuple[tuple[str, str, str | None], ...] = (
    ("sensing", "sensing", None),
    ("algorithm", "vision algorithm", None),
    ("latency_compensation", "latency compensation", None),
    ("planner", "planner", None),
    ("reached_desired_pose_s", "desired pose reached, estimate (s)", "reached_desired_pose_s"),
    ("reached_desired_pose_truth_s", "desired pose reached, truth (s)", None),
    ("capture_started_s", "capture started (s)", None),
    ("captured_s", "captured (s)", "captured_s"),
    ("success", "success", None),
    ("failure_reason", "failure reason", None),
    ("min_clearance_m", "minimum clearance (m)", None),
    ("collisions", "contacts", None),
    ("propellant_kg", "propellant used (kg)", None),
    ("measurements.frames", "vision frames", None),
    ("measurements.ok", "vision frames ok", None),
    ("measurements.accepted", "measurements fused", None),
    ("nees.mean", "NEES, mean", None),
    ("nees.lower", "NEES, lower bound", None),
    ("nees.upper", "NEES, upper bound", None),
    ("wall_time_s", "wall time (s)", None),
    ("realtime_factor", "× real time", None),
)


def _lookup(events: Mapping[str, Any], dotted: str) -> Any:
    value: Any = events
    for part in dotted.split("."):
        if not isinstance(value, Mapping) or part not in value:
            return None
        value = value[part]
    if isinstance(value, list):
        return len(value)
    if isinstance(value, Mapping):
        return None
    return value


def events_table(
    runs: Sequence[tuple[str, MissionEvents | None]], published: Mapping[str, Any]
) -> Table:
    """events.json of each run beside the paper's times."""
    cl = published["closed_loop"]
    plain = [ev.to_dict() if ev is not None else None for _, ev in runs]
    rows = []
    for key, label, paper_key in EVENT_ROWS:
        values = [_lookup(ev, key) if ev else None for ev in plain]
        paper = cl.get(paper_key) if paper_key else None
        if all(v is None for v in values) and paper is None:
            continue
        rows.append((label, None if paper is None else float(paper), *values))
    return Table(
        "events",
        "Events of the mission",
        ("event", "paper", *(label for label, _ in runs)),
        tuple(rows),
        note=(
            "From events.json (docs/closed-loop-schema.md). The paper reaches the desired "
            f"rendezvous pose at {cl['reached_desired_pose_s']:g} s and grasps the target at "
            f"{cl['captured_s']:g} s (Section 6.2.2)."
        ),
        digits=3,
    )


def capture_table(runs: Sequence[tuple[str, CaptureMetrics]]) -> Table:
    """The grasp of each run: with a CP&C run and a separated one, the paper's comparison."""
    metrics = (
        ("planner", lambda m: m.planner or None),
        ("capture started (s)", lambda m: m.capture_started_s),
        ("captured (s)", lambda m: m.captured_s),
        ("time to capture (s)", lambda m: m.time_to_capture_s),
        ("final end-effector position error (m)", lambda m: m.ee_position_error_m),
        ("final end-effector attitude error (°)", lambda m: m.ee_attitude_error_deg),
        ("base position disturbance during capture (m)", lambda m: m.base_position_disturbance_m),
        ("base attitude disturbance during capture (°)", lambda m: m.base_attitude_disturbance_deg),
        ("minimum clearance (m)", lambda m: m.min_clearance_m),
    )
    planners = {m.planner for _, m in runs}
    title = "CP&C against separated" if {"cpc", "separated"} <= planners else "The capture"
    return Table(
        "capture",
        title,
        ("", *(label for label, _ in runs)),
        tuple((name, *(get(m) for _, m in runs)) for name, get in metrics),
        note=(
            "From closed_loop.parquet and events.json: the capture runs from its start to the "
            "grasp (or the end of the run); the end-effector error is |Σ_E relative to Σ_Cap| "
            "at its end; the base disturbance is the largest change of the base's position "
            "(Σ_O2) and attitude over it."
        ),
        digits=4,
    )


def bench_table(rows: Sequence[Mapping[str, str]]) -> Table:
    """bench/vision.csv: each algorithm on the run's recorded images."""
    cols = ["algorithm", "frames ok", "ms/pair (mean)", "ms/pair (median)", "SPEED score"]
    names = [("r2", "R1→R2"), ("cap", "R1→Cap")]
    axes = ("x", "y", "z", "psi1", "psi2", "psi3")
    for _, label in names:
        cols += [f"{label} RMS {a} ({'mm' if k < 3 else '°'})" for k, a in enumerate(AXIS_LABELS)]
    out = []
    for r in rows:
        row: list[Cell] = [
            r["algorithm"],
            f"{r['ok']}/{r['frames']}",
            _f(r["ms_per_pair"]),
            _f(r["ms_median"]),
            _f(r["speed_score"]),
        ]
        for key, _ in names:
            for k, a in enumerate(axes):
                v = _f(r.get(f"{key}_{a}_rms"))
                row.append(None if v is None else v * (1000.0 if k < 3 else 1.0))
        out.append(tuple(row))
    return Table(
        "vision_benchmark",
        "Vision benchmark on the recorded images",
        tuple(cols),
        tuple(out),
        note=(
            "bench/vision.csv (capturekit bench vision): every registered algorithm on the "
            "same stereo pairs; times on one core of the machine that made the run."
        ),
        digits=2,
    )


def manifest_tables(manifest: Mapping[str, Any]) -> list[Table]:
    """The manifest: stages, their artifacts with checksums, and the software versions."""
    stages = manifest.get("stages", {})
    stage_rows = []
    artifact_rows = []
    for name, entry in stages.items():
        arts = entry.get("artifacts", {})
        stage_rows.append(
            (
                name,
                _f(entry.get("wall_time_s")),
                len(arts),
                sum(int(a.get("bytes", 0)) for a in arts.values()) / 1e6,
                "inputs" in entry,
            )
        )
        for path, info in arts.items():
            artifact_rows.append(
                (
                    name,
                    path,
                    int(info.get("bytes", 0)),
                    str(info.get("sha256", ""))[:16],
                    str(info.get("content_sha256", ""))[:16] or None,
                )
            )
    versions = manifest.get("versions", {})
    return [
        Table(
            "manifest_stages",
            "Stages",
            ("stage", "wall time (s)", "artifacts", "MB", "inputs recorded"),
            tuple(stage_rows),
            note="manifest.json: each stage's last run (inputs recorded by capturekit run).",
            digits=2,
        ),
        Table(
            "manifest_artifacts",
            "Artifacts",
            ("stage", "artifact", "bytes", "sha256 (first 16)", "content sha256 (first 16)"),
            tuple(artifact_rows),
            note=(
                "Content SHA-256 of a Parquet table: its deterministic columns, wall-clock "
                "timing columns (ms_*) left out; equal for equal scenarios and seeds."
            ),
        ),
        Table(
            "versions",
            "Software",
            ("package", "version"),
            tuple((k, str(v)) for k, v in versions.items()),
        ),
    ]
