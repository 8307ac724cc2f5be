"""The closed-loop table of ``stages.replay``: its columns (closed_loop.parquet,
docs/closed-loop-schema.md) and one row of them per GNC record."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.gnc.closed_loop import GncRecord
from capturekit.core.mission.truth import ColumnSpec
from capturekit.core.spatial.frames import (
    FloatArray,
    quat_wxyz_from_rotation,
    rotation_from_quat_wxyz,
)


def closed_loop_columns(n_thrusters: int) -> list[ColumnSpec]:
    """Schema of closed_loop.parquet (docs/closed-loop-schema.md)."""
    specs = [
        ColumnSpec("time", "s", "GNC instant"),
        ColumnSpec("phase", "", "acquire, approach, station_keep, hold, capture, captured", "str"),
    ]

    def pose(prefix: str, desc: str) -> list[ColumnSpec]:
        return [ColumnSpec(f"{prefix}_position_{c}", "m", desc) for c in "xyz"] + [
            ColumnSpec(f"{prefix}_quat_{c}", "1", desc) for c in "wxyz"
        ]

    def vec(prefix: str, unit: str, desc: str) -> list[ColumnSpec]:
        return [ColumnSpec(f"{prefix}_{c}", unit, desc) for c in "xyz"]

    specs += pose("r1_r2", "Σ_R2 in Σ_R1, truth") + pose("r1_cap", "Σ_Cap in Σ_R1, truth")
    specs += pose("base", "base CM in Σ_O2, truth") + pose("target", "target CM in Σ_O2, truth")
    specs += [ColumnSpec(f"joint_angle_{k}", "rad", "truth") for k in range(1, 7)]
    specs += [ColumnSpec(f"joint_rate_{k}", "rad/s", "truth") for k in range(1, 7)]
    specs += pose("ref_r1_r2", "guidance reference of Σ_R2 in Σ_R1")
    specs += pose("est_r1_r2", "navigation estimate of Σ_R2 in Σ_R1")
    specs += vec("est_velocity", "m/s", "estimated rate of R2's origin, R1 axes")
    specs += vec("est_omega", "rad/s", "estimated rate of R2 relative to R1, R1 axes")
    specs += vec("est_gyro_bias", "rad/s", "estimated gyro bias")
    specs += vec("gyro_rate", "rad/s", "the rate gyro's reading, base axes")
    for name, unit in (
        ("position", "m"),
        ("velocity", "m/s"),
        ("attitude", "rad"),
        ("omega", "rad/s"),
        ("gyro_bias", "rad/s"),
    ):
        specs += vec(f"std_{name}", unit, f"1σ of the filter's {name} error state")
    specs += vec("err_position", "m", "estimate − truth, R1→R2 position, R1 axes")
    specs += vec("err_attitude", "deg", "rotation vector of R_est R_truthᵀ")
    specs.append(ColumnSpec("nees", "1", "NEES of the R1→R2 pose (6 dof)"))
    specs.append(ColumnSpec("meas_time", "s", "image time of the measurement arrived now"))
    specs.append(ColumnSpec("meas_status", "", "its vision status, none when none", "str"))
    specs.append(ColumnSpec("meas_accepted", "1", "1 when fused", "int64"))
    specs.append(ColumnSpec("meas_noise_scale", "1", "the filter's scale on the poses' R"))
    specs += pose("meas_r1_r2", "the measurement")
    specs += vec("cmd_force", "N", "force asked of the thrusters, base axes")
    specs += vec("cmd_torque", "N·m", "torque asked of the thrusters, base axes")
    specs += vec("thrust_force", "N", "mean thruster force over the step, base axes")
    specs += vec("thrust_torque", "N·m", "mean thruster torque over the step, base axes")
    specs += [
        ColumnSpec(f"thruster_on_ms_{i:02d}", "ms", f"on-time of thruster {i}")
        for i in range(1, n_thrusters + 1)
    ]
    specs.append(ColumnSpec("propellant_kg", "kg", "propellant used so far"))
    specs += vec("ee_cap_position", "m", "Σ_E − the grasp point on Σ_Cap, Σ_Cap axes, truth")
    specs += vec("ee_cap_attitude", "deg", "Σ_E's rotation from the grasp pose, Σ_Cap axes")
    specs += [
        ColumnSpec(f"joint_command_{k}", "rad", "the arm's joint position command")
        for k in range(1, 7)
    ]
    specs += vec("wrist_force", "N", "the wrist force/torque sensor's force, link 6 axes")
    specs += vec("wrist_torque", "N·m", "its torque about link 6's origin, link 6 axes")
    specs.append(ColumnSpec("wrist_force_peak", "N", "largest |force| read since the last row"))
    return specs


def wrist_rows(log: dict[str, FloatArray] | None, times_s: FloatArray, step_s: float) -> FloatArray:
    """(n, 7) wrist columns at the table's times from the sensor's readings (``log``:
    time, force, torque, one reading per control step): the reading of the step starting
    at each time, and the largest |force| read since the previous time; NaN without a
    sensor or a reading."""
    out = np.full((len(times_s), 7), np.nan)
    if log is None or log["time"].size == 0:
        return out
    t, f, tau = log["time"], log["force"], log["torque"]
    f_norm = np.linalg.norm(f, axis=1)
    tol = 0.25 * step_s
    prev = -np.inf
    for i, ti in enumerate(np.asarray(times_s, float)):
        j = int(np.searchsorted(t, ti - tol))
        if j < t.size and abs(t[j] - ti) <= tol:
            out[i, :3], out[i, 3:6] = f[j], tau[j]
        span = (t > prev + tol) & (t <= ti + tol)
        if span.any():
            out[i, 6] = f_norm[span].max()
        prev = ti
    return out


def _quats(R: FloatArray) -> FloatArray:
    """Scalar-first quaternions (n, 4) of rotation matrices (n, 3, 3); NaN where a matrix is
    not finite (no estimate, no reference)."""
    out = np.full((R.shape[0], 4), np.nan)
    ok = np.all(np.isfinite(R), axis=(1, 2))
    if ok.any():
        out[ok] = quat_wxyz_from_rotation(Rotation.from_matrix(R[ok]))
    return out


def _transforms(cols: dict[str, FloatArray], prefix: str, rows: np.ndarray) -> FloatArray:
    """(n, 4, 4) transforms of a table's ``{prefix}_position_*``/``_quat_*`` at ``rows``
    (``truth.transform_from_columns`` of each row)."""
    q = np.column_stack([cols[f"{prefix}_quat_{c}"][rows] for c in "wxyz"])
    T = np.tile(np.eye(4), (rows.size, 1, 1))
    T[:, :3, :3] = rotation_from_quat_wxyz(q).as_matrix()
    T[:, :3, 3] = np.column_stack([cols[f"{prefix}_position_{c}"][rows] for c in "xyz"])
    return T


def _pose_columns(table: dict[str, Any], prefix: str, T: FloatArray) -> None:
    for i, c in enumerate("xyz"):
        table[f"{prefix}_position_{c}"] = T[:, i, 3].copy()
    q = _quats(T[:, :3, :3])
    for i, c in enumerate("wxyz"):
        table[f"{prefix}_quat_{c}"] = q[:, i]


def _xyz_columns(table: dict[str, Any], prefix: str, values: FloatArray) -> None:
    for i, c in enumerate("xyz"):
        table[f"{prefix}_{c}"] = values[:, i]


def _errors(
    T_est: FloatArray, T_true: FloatArray, valid: np.ndarray, pose_cov: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(estimate − truth) errors (n, 6: position, rotation vector of R_est R_trueᵀ) and the
    NEES in the filter's own error coordinates (attitude right-multiplicative in Σ_R2)."""
    n = T_est.shape[0]
    err = np.full((n, 6), np.nan)
    R_est, R_true = T_est[:, :3, :3], T_true[:, :3, :3]
    err[valid, :3] = T_est[valid, :3, 3] - T_true[valid, :3, 3]
    if valid.any():
        R = R_est[valid] @ R_true[valid].transpose(0, 2, 1)
        err[valid, 3:] = Rotation.from_matrix(R).as_rotvec()
    nees = np.full(n, np.nan)
    m = valid & np.all(np.isfinite(pose_cov), axis=(1, 2))
    if m.any():
        e = err[m].copy()
        e[:, 3:] = Rotation.from_matrix(R_true[m].transpose(0, 2, 1) @ R_est[m]).as_rotvec()
        x = np.linalg.solve(pose_cov[m], e[..., None])[..., 0]
        nees[m] = [float(a @ b) for a, b in zip(e, x, strict=True)]
    return err, nees


def closed_loop_table(
    records: list[GncRecord],
    truth_cols: dict[str, FloatArray],
    rows: list[int],
    n_thr: int,
    step_ms: float,
    hold_command: list[float],
    T_cap_from_grasp: FloatArray,
    wrist: FloatArray,
) -> tuple[dict[str, np.ndarray], FloatArray, FloatArray]:
    """The table's columns (``closed_loop_columns``), one row per GNC record, record i at
    truth row ``rows[i]``; also the pose errors (n, 6) and the NEES (n,). Computed for all
    records at once (``wrist``: the rows' seven wrist columns, ``wrist_rows``):
    scipy's and numpy's batched forms give each row what they give it
    alone, bit for bit (tests/stages/test_replay_table.py)."""
    k = np.asarray(rows, dtype=int)
    n = k.size
    cols = truth_cols
    table: dict[str, Any] = {"time": np.array([r.time_s for r in records], dtype=float)}
    table["phase"] = np.array([r.phase.value for r in records], dtype=object)
    T_true = _transforms(cols, "r1_r2", k)
    for prefix in ("r1_r2", "r1_cap", "base", "target"):
        for c in "xyz":
            table[f"{prefix}_position_{c}"] = cols[f"{prefix}_position_{c}"][k]
        for c in "wxyz":
            table[f"{prefix}_quat_{c}"] = cols[f"{prefix}_quat_{c}"][k]
    for j in range(1, 7):
        table[f"joint_angle_{j}"] = cols[f"joint_angle_{j}"][k]
    for j in range(1, 7):
        table[f"joint_rate_{j}"] = cols[f"joint_rate_{j}"][k]
    T_est = np.array([r.T_est for r in records], dtype=float).reshape(n, 4, 4)
    _pose_columns(table, "ref_r1_r2", np.array([r.T_ref for r in records]).reshape(n, 4, 4))
    _pose_columns(table, "est_r1_r2", T_est)

    def stack(get: Any, width: int) -> FloatArray:
        return np.array([get(r) for r in records], dtype=float).reshape(n, width)

    _xyz_columns(table, "est_velocity", stack(lambda r: r.velocity_in_r1, 3))
    _xyz_columns(table, "est_omega", stack(lambda r: r.omega_in_r1, 3))
    _xyz_columns(table, "est_gyro_bias", stack(lambda r: r.gyro_bias, 3))
    _xyz_columns(table, "gyro_rate", stack(lambda r: r.gyro_rate, 3))
    std = stack(lambda r: r.std, 15)
    for i, name in enumerate(("position", "velocity", "attitude", "omega", "gyro_bias")):
        _xyz_columns(table, f"std_{name}", std[:, 3 * i : 3 * i + 3])
    valid = np.array([r.nav_valid for r in records], dtype=bool)
    err, nees = _errors(T_est, T_true, valid, stack(lambda r: r.pose_cov, 36).reshape(n, 6, 6))
    _xyz_columns(table, "err_position", err[:, :3])
    _xyz_columns(table, "err_attitude", np.degrees(err[:, 3:]))
    table["nees"] = nees
    arrivals = [r.arrival for r in records]
    table["meas_time"] = np.array(
        [a.image_time_s if a is not None else np.nan for a in arrivals], dtype=float
    )
    table["meas_status"] = np.array(
        [a.status if a is not None else "none" for a in arrivals], dtype=object
    )
    table["meas_accepted"] = np.array([int(r.accepted) for r in records])
    table["meas_noise_scale"] = np.array([r.noise_scale for r in records], dtype=float)
    meas = [a.T_r1_from_r2 if a is not None else None for a in arrivals]
    T_meas = np.array([np.full((4, 4), np.nan) if T is None else T for T in meas])
    _pose_columns(table, "meas_r1_r2", T_meas.reshape(n, 4, 4))
    _xyz_columns(table, "cmd_force", stack(lambda r: r.cmd_force, 3))
    _xyz_columns(table, "cmd_torque", stack(lambda r: r.cmd_torque, 3))
    _thruster_columns(table, records, n_thr, step_ms)
    table["propellant_kg"] = np.array([r.propellant_kg for r in records], dtype=float)
    jc = stack(lambda r: r.joint_command if r.joint_command is not None else hold_command, 6)
    _arm_columns(
        table,
        _transforms(cols, "r1_cap", k),
        _transforms(cols, "r1_ee", k),
        T_cap_from_grasp,
        jc,
        wrist,
    )
    return {s.name: table[s.name] for s in closed_loop_columns(n_thr)}, err, nees


def _thruster_columns(
    table: dict[str, Any], records: list[GncRecord], n_thr: int, step_ms: float
) -> None:
    """Mean thrust force and torque over each record's step, and each thruster's on-time."""
    zero3 = [0.0, 0.0, 0.0]
    for what in ("force", "torque"):
        mean = np.array([_mean(r, what, zero3) for r in records], dtype=float).reshape(-1, 3)
        _xyz_columns(table, f"thrust_{what}", mean)
    on_ms = np.array(
        [
            [s * step_ms for s in r.thrusters.on_steps]
            if r.thrusters is not None
            else [0.0] * n_thr
            for r in records
        ],
        dtype=float,
    ).reshape(-1, n_thr)
    for i in range(n_thr):
        table[f"thruster_on_ms_{i + 1:02d}"] = on_ms[:, i]


def _arm_columns(
    table: dict[str, Any],
    T_r1_from_cap: FloatArray,
    T_r1_from_ee: FloatArray,
    T_cap_from_grasp: FloatArray,
    joint_command: FloatArray,
    wrist: FloatArray,
) -> None:
    """The end effector's error from the grasp pose, the joint commands (n, 6) and the
    wrist sensor's seven columns (n, 7)."""
    e = _grasp_errors(
        np.linalg.inv(T_r1_from_cap) @ T_r1_from_ee, np.asarray(T_cap_from_grasp, dtype=float)
    )
    _xyz_columns(table, "ee_cap_position", e[:, :3])
    _xyz_columns(table, "ee_cap_attitude", np.degrees(e[:, 3:]))
    for j in range(6):
        table[f"joint_command_{j + 1}"] = joint_command[:, j]
    w = np.asarray(wrist, dtype=float).reshape(-1, 7)
    _xyz_columns(table, "wrist_force", w[:, :3])
    _xyz_columns(table, "wrist_torque", w[:, 3:6])
    table["wrist_force_peak"] = w[:, 6]


def _grasp_errors(T_cap_from_ee: FloatArray, G: FloatArray) -> FloatArray:
    """``core.capture.grasp_error`` of each Σ_E pose (n, 4, 4) in Σ_Cap (Fig. 19): position
    less the grasp point, rotation vector of R_grasp⁻¹ R_E, Σ_Cap axes."""
    dR = T_cap_from_ee[:, :3, :3] @ G[:3, :3].T
    pos = T_cap_from_ee[:, :3, 3] - G[:3, 3]
    return np.concatenate([pos, Rotation.from_matrix(dR).as_rotvec()], axis=1)


def _mean(rec: GncRecord, what: str, default: list[float]) -> Any:
    th = rec.thrusters
    if th is None:
        return default
    return th.mean_force_xyz if what == "force" else th.mean_torque_xyz
