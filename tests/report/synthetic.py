"""A synthetic closed-loop run with exactly the columns of docs/closed-loop-schema.md.

The column list is read from the schema document itself, so that the report's figures and
tables are tested against the contract the closed loop writes, not against a copy of it.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.mission.events import MissionEvents
from capturekit.core.mission.truth import ColumnSpec
from capturekit.core.spatial.frames import quat_wxyz_from_rotation
from capturekit.io.events import write_events
from capturekit.io.parquet import write_table
from tests.core.mission.example_events import example_events

REPO = Path(__file__).resolve().parents[2]
SCHEMA_DOC = REPO / "docs" / "closed-loop-schema.md"
SCHEMA = "capturekit.closed_loop/1"
THRUSTERS = 12


def schema_columns(thrusters: int = THRUSTERS) -> list[ColumnSpec]:
    """The columns the schema document lists, patterns expanded."""
    text = SCHEMA_DOC.read_text()
    table = text.split("## Table columns", 1)[1].split("## events.json", 1)[0]
    specs: list[ColumnSpec] = []
    for line in table.splitlines():
        if not line.startswith("| `"):
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        names = re.findall(r"`([^`]+)`", cells[0])
        dtype = {"str": "str", "int64": "int64"}.get(cells[1], "float64")
        for pattern in names:
            if pattern.endswith("_*"):
                stem = pattern[:-2]
                comps = "wxyz" if stem.endswith("quat") else "xyz"
                expanded = [f"{stem}_{c}" for c in comps]
            elif pattern.endswith("_1..6"):
                expanded = [f"{pattern[:-5]}_{k}" for k in range(1, 7)]
            elif pattern.endswith("_01..NN"):
                expanded = [f"{pattern[:-7]}_{k:02d}" for k in range(1, thrusters + 1)]
            else:
                expanded = [pattern]
            specs += [ColumnSpec(n, cells[1], cells[-1], dtype) for n in expanded]
    return specs


def _quats(euler_deg: np.ndarray) -> np.ndarray:
    return quat_wxyz_from_rotation(Rotation.from_euler("ZYX", euler_deg, degrees=True))


def closed_loop_columns(
    duration_s: float = 20.0,
    rate_hz: float = 10.0,
    error_scale: float = 1.0,
    planner_lag_s: float = 0.0,
) -> dict[str, np.ndarray]:
    """A plausible mission at ``rate_hz``: approach from the paper's initial R1→R2 to the
    desired pose by 12 s, station keeping, capture from 15 s, grasp at 19 s (+ lag).

    Known figures: the position estimate error is ``0.01·error_scale·sin`` per axis
    (largest component 0.01·error_scale m), the attitude error ``0.5·error_scale`` ° per
    axis at most; the estimate exists from 0.5 s."""
    t = np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)
    n = t.size
    s = np.clip(t / 12.0, 0.0, 1.0)[:, None]
    start, goal = np.array([4.6256, 0.7285, 0.7390]), np.array([1.6, 0.0, 0.0])
    pos = start + s * (goal - start)
    att = (1.0 - s) * np.array([6.5323, -7.4502, 11.6355])
    cols: dict[str, np.ndarray] = {"time": t}
    phase = np.where(t < 0.5, "acquire", "approach").astype(object)
    captured = 19.0 + planner_lag_s
    phase[(t >= 12.0) & (t < 15.0)] = "station_keep"
    phase[(t >= 15.0) & (t < captured)] = "capture"
    phase[t >= captured] = "captured"
    cols["phase"] = phase
    e_pos = 0.01 * error_scale * np.column_stack([np.sin(t), np.cos(t), np.sin(2 * t)])
    e_att = 0.5 * error_scale * np.column_stack([np.sin(t), np.cos(1.3 * t), np.sin(0.7 * t)])
    est_pos, est_att = pos + e_pos, att + e_att
    est_pos[t < 0.5] = np.nan
    est_att[t < 0.5] = np.nan
    for prefix, p, a in (
        ("r1_r2", pos, att),
        ("est_r1_r2", est_pos, est_att),
        ("ref_r1_r2", pos, att),
        ("meas_r1_r2", pos + 0.5 * e_pos, att + 0.5 * e_att),
        ("r1_cap", pos + np.array([0.0, -0.05, 0.22]), att + np.array([100.0, -45.0, 156.0])),
        ("base_position", None, None),
    ):
        if p is None:
            continue
        q = np.full((n, 4), np.nan)
        good = np.all(np.isfinite(a), axis=1)
        q[good] = _quats(a[good])
        for k, c in enumerate("xyz"):
            cols[f"{prefix}_position_{c}"] = p[:, k]
        for k, c in enumerate("wxyz"):
            cols[f"{prefix}_quat_{c}"] = q[:, k]
    # Rotation vector of R_est R_truthᵀ, as the schema defines err_attitude.
    err_att = np.full((n, 3), np.nan)
    good = np.all(np.isfinite(est_att), axis=1)
    R_est = Rotation.from_euler("ZYX", est_att[good], degrees=True)
    R_true = Rotation.from_euler("ZYX", att[good], degrees=True)
    err_att[good] = np.degrees((R_est * R_true.inv()).as_rotvec())
    for k, c in enumerate("xyz"):
        cols[f"err_position_{c}"] = est_pos[:, k] - pos[:, k]
        cols[f"err_attitude_{c}"] = err_att[:, k]
    base = np.column_stack([-5.5 + 3.1 * s[:, 0], 0.15 - 0.15 * s[:, 0], -0.3 + 0.3 * s[:, 0]])
    base[t >= 15.0] += 0.002 * np.clip(t[t >= 15.0] - 15.0, 0, 4)[:, None] * [1.0, 0.0, 0.0]
    for k, c in enumerate("xyz"):
        cols[f"base_position_{c}"] = base[:, k]
        cols[f"target_position_{c}"] = np.zeros(n)
    for k, c in enumerate("wxyz"):
        cols[f"base_quat_{c}"] = _quats(
            np.column_stack([-2 + 2 * s[:, 0], 3 - 3 * s[:, 0], -4 + 4 * s[:, 0]])
        )[:, k]
        cols[f"target_quat_{c}"] = _quats(np.tile([5.0, -4.0, 8.0], (n, 1)))[:, k]
    theta0 = np.radians([0.0, -36.0, 39.0, 180.0, -131.0, 133.0])
    arm = np.clip((t - 15.0) / 4.0, 0.0, 1.0)[:, None]
    theta = theta0 + arm * np.radians([10.0, 20.0, -15.0, 5.0, 30.0, -10.0])
    for k in range(6):
        cols[f"joint_angle_{k + 1}"] = theta[:, k]
        cols[f"joint_rate_{k + 1}"] = np.gradient(theta[:, k], t)
        cols[f"joint_command_{k + 1}"] = theta[:, k] + 0.001
    ee = np.clip(1.0 - (t - 15.0) / 4.0, 0.0, 1.0)[:, None] * np.array([0.3, -0.2, 0.5])
    ee[t < 15.0] = ee[t >= 15.0][0]
    for k, c in enumerate("xyz"):
        cols[f"ee_cap_position_{c}"] = ee[:, k]
        cols[f"ee_cap_attitude_{c}"] = 40.0 * ee[:, k]
    cols["propellant_kg"] = 0.01 * t
    cols["meas_time"] = np.where(np.arange(n) % 3 == 0, t - 0.5, np.nan)
    cols["meas_status"] = np.where(np.arange(n) % 3 == 0, "ok", "none").astype(object)
    cols["meas_accepted"] = (np.arange(n) % 3 == 0).astype(np.int64)
    cols["nees"] = np.full(n, 12.0)
    # Everything else in the schema: zeros (rates, covariances, commands, thrusters).
    for spec in schema_columns():
        if spec.name not in cols:
            cols[spec.name] = np.zeros(n)
    return cols


def typed_events(planner: str = "cpc", captured_s: float | None = 19.0) -> MissionEvents:
    """A run's events (``tests.core.mission.example_events``)."""
    return example_events(planner, captured_s)


def events(planner: str = "cpc", captured_s: float | None = 19.0) -> dict:
    """The same in events.json's layout, for the figures and metrics that read it so."""
    return typed_events(planner, captured_s).to_dict()


def write_closed_loop(run_dir: Path, planner: str = "cpc", **kw: float) -> dict[str, np.ndarray]:
    """closed_loop.parquet and events.json of a synthetic run in ``run_dir``."""
    cols = closed_loop_columns(**kw)
    write_table(
        run_dir / "closed_loop.parquet", cols, schema_columns(), SCHEMA, {"planner": planner}
    )
    captured = 19.0 + kw.get("planner_lag_s", 0.0)
    write_events(run_dir / "events.json", typed_events(planner, captured))
    return cols
