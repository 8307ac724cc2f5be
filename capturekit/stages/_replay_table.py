"""The closed-loop table of ``stages.replay``: its columns (closed_loop.parquet,
docs/closed-loop-schema.md) and one row of them per GNC record."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.gnc.closed_loop import GncRecord
from capturekit.core.mission.truth import ColumnSpec, transform_from_columns
from capturekit.core.spatial.frames import FloatArray, quat_wxyz_from_rotation


def closed_loop_columns(n_thrusters: int) -> list[ColumnSpec]:
    """Schema of closed_loop.parquet (docs/closed-loop-schema.md)."""
    specs = [
        ColumnSpec("time", "s", "GNC instant"),
        ColumnSpec("phase", "", "acquire, approach, station_keep, capture, captured", "str"),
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
