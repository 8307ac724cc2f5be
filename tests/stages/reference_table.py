"""The closed-loop table row by row: ``_replay_table.closed_loop_table``'s straightforward
form (one record at a time, as the stage computed it before the table was batched), the
reference it is checked against bit for bit (``test_replay_table.py``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.gnc.closed_loop import GncRecord
from capturekit.core.mission.truth import transform_from_columns
from capturekit.core.spatial.frames import FloatArray, quat_wxyz_from_rotation
from capturekit.stages._replay_table import closed_loop_columns


def _quat(R: FloatArray) -> FloatArray:
    if not np.all(np.isfinite(R)):
        return np.full(4, np.nan)
    return quat_wxyz_from_rotation(Rotation.from_matrix(R))


def _pose_values(T: FloatArray) -> list[float]:
    return [*np.asarray(T[:3, 3], float).tolist(), *_quat(T[:3, :3]).tolist()]


def _ee_in_cap(cols: dict[str, FloatArray], k: int, T_cap_from_grasp: FloatArray) -> list[float]:
    """Σ_E's error from the grasp pose on Σ_Cap at truth row k (``core.capture.grasp_error``:
    position and rotation vector in Σ_Cap axes, zero at the grasp; Fig. 19), in m and deg."""
    from capturekit.core.arm.capture import grasp_error

    T_r1_from_cap = transform_from_columns(cols, "r1_cap", k)
    T_r1_from_ee = transform_from_columns(cols, "r1_ee", k)
    e = grasp_error(np.linalg.inv(T_r1_from_cap) @ T_r1_from_ee, T_cap_from_grasp)
    return [*e[:3].tolist(), *np.degrees(e[3:]).tolist()]


def table_row(
    rec: GncRecord,
    truth_cols: dict[str, FloatArray],
    k: int,
    n_thr: int,
    step_ms: float,
    joint_command: list[float],
    T_cap_from_grasp: FloatArray,
    wrist: list[float],
) -> tuple[list[Any], FloatArray, FloatArray]:
    """One table row; also the pose error (6,) and its NEES input. ``wrist``: the row's
    seven wrist columns (``wrist_rows``)."""
    cols = truth_cols
    T_true = transform_from_columns(cols, "r1_r2", k)
    err = np.full(6, np.nan)
    if rec.nav_valid:
        err[:3] = rec.T_est[:3, 3] - T_true[:3, 3]
        err[3:] = Rotation.from_matrix(rec.T_est[:3, :3] @ T_true[:3, :3].T).as_rotvec()
    # NEES in the filter's own error coordinates: attitude right-multiplicative in Σ_R2.
    nees = np.nan
    if rec.nav_valid and np.all(np.isfinite(rec.pose_cov)):
        e = err.copy()
        e[3:] = Rotation.from_matrix(T_true[:3, :3].T @ rec.T_est[:3, :3]).as_rotvec()
        nees = float(e @ np.linalg.solve(rec.pose_cov, e))
    truth_part: list[Any] = []
    for prefix in ("r1_r2", "r1_cap", "base", "target"):
        truth_part += [cols[f"{prefix}_position_{c}"][k] for c in "xyz"]
        truth_part += [cols[f"{prefix}_quat_{c}"][k] for c in "wxyz"]
    truth_part += [cols[f"joint_angle_{j}"][k] for j in range(1, 7)]
    truth_part += [cols[f"joint_rate_{j}"][k] for j in range(1, 7)]
    a = rec.arrival
    meas_T = a.T_r1_from_r2 if a is not None and a.T_r1_from_r2 is not None else None
    th = rec.thrusters
    on_ms = [s * step_ms for s in th.on_steps] if th is not None else [0.0] * n_thr
    row = [
        rec.time_s,
        rec.phase.value,
        *truth_part,
        *_pose_values(rec.T_ref),
        *_pose_values(rec.T_est),
        *rec.velocity_in_r1.tolist(),
        *rec.omega_in_r1.tolist(),
        *rec.gyro_bias.tolist(),
        *rec.gyro_rate.tolist(),
        *rec.std[0:3].tolist(),
        *rec.std[3:6].tolist(),
        *rec.std[6:9].tolist(),
        *rec.std[9:12].tolist(),
        *rec.std[12:15].tolist(),
        *err[:3].tolist(),
        *np.degrees(err[3:]).tolist(),
        nees,
        a.image_time_s if a is not None else np.nan,
        a.status if a is not None else "none",
        int(rec.accepted),
        rec.noise_scale,
        *(_pose_values(meas_T) if meas_T is not None else [np.nan] * 7),
        *rec.cmd_force.tolist(),
        *rec.cmd_torque.tolist(),
        *(th.mean_force_xyz.tolist() if th is not None else [0.0] * 3),
        *(th.mean_torque_xyz.tolist() if th is not None else [0.0] * 3),
        *on_ms,
        rec.propellant_kg,
        *_ee_in_cap(cols, k, T_cap_from_grasp),
        *joint_command,
        *wrist,
    ]
    return row, err, np.array([nees])


def reference_table(
    records: list[GncRecord],
    cols: dict[str, FloatArray],
    ks: list[int],
    n_thr: int,
    step_ms: float,
    hold: list[float],
    T_grasp: FloatArray,
    wrist: FloatArray,
) -> tuple[dict[str, np.ndarray], FloatArray, FloatArray]:
    rows, errs, nees = [], [], []
    for i, (rec, k) in enumerate(zip(records, ks, strict=True)):
        jc = rec.joint_command.tolist() if rec.joint_command is not None else hold
        row, err, ne = table_row(rec, cols, k, n_thr, step_ms, jc, T_grasp, wrist[i].tolist())
        rows.append(row)
        errs.append(err)
        nees.append(ne[0])
    table = {
        s.name: np.array([r[i] for r in rows], dtype=object if s.dtype == "str" else None)
        for i, s in enumerate(closed_loop_columns(n_thr))
    }
    return table, np.array(errs), np.array(nees)
