"""The report's figures of merit, from the columns of a run's tables.

Columns are those of ``frames.parquet``, ``measurements.parquet`` and ``closed_loop.parquet``
(docs/closed-loop-schema.md), as dicts of numpy arrays. Errors are measured (or estimated)
minus true; positions in m, angles in degrees.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from capturekit.core.gnc.closed_loop import APPROACH_PHASES
from capturekit.core.mission.metrics import ErrorSummary, pose_errors
from capturekit.core.spatial.frames import (
    FloatArray,
    euler_zyx_deg,
    rotation_from_quat_wxyz,
    transform,
)
from capturekit.errors import ArtifactError

Columns = Mapping[str, np.ndarray]
TARGETS = (("r1_r2", "R1→R2"), ("r1_cap", "R1→Cap"))
AXIS_LABELS = ("x", "y", "z", "ψ1", "ψ2", "ψ3")


def require(cols: Columns, names: Sequence[str], what: str) -> None:
    """One clear error when a table lacks a column a figure or table needs."""
    missing = [n for n in names if n not in cols]
    if missing:
        raise ArtifactError(f"{what}: missing column {missing[0]!r}")


def vector(cols: Columns, prefix: str, components: str = "xyz") -> FloatArray:
    """(n, k) array of the columns ``prefix_x`` … (``components`` as one letter each)."""
    return np.column_stack([np.asarray(cols[f"{prefix}_{c}"], float) for c in components])


def joints(cols: Columns, prefix: str = "joint_angle") -> FloatArray:
    return np.column_stack([np.asarray(cols[f"{prefix}_{k}"], float) for k in range(1, 7)])


def euler_deg(quat_wxyz: FloatArray) -> FloatArray:
    """The paper's Z-Y-X Euler angles (n, 3) of quaternions (n, 4); NaN rows stay NaN."""
    q = np.atleast_2d(np.asarray(quat_wxyz, float))
    out = np.full((q.shape[0], 3), np.nan)
    ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
    if ok.any():
        out[ok] = euler_zyx_deg(rotation_from_quat_wxyz(q[ok]))
    return out


def pose_deg(cols: Columns, prefix: str) -> FloatArray:
    """(n, 6) position (m) and Z-Y-X Euler angles (deg) of the pose columns ``prefix_*``."""
    return np.hstack(
        [vector(cols, f"{prefix}_position"), euler_deg(vector(cols, f"{prefix}_quat", "wxyz"))]
    )


def transforms(cols: Columns, prefix: str) -> FloatArray:
    p, q = vector(cols, f"{prefix}_position"), vector(cols, f"{prefix}_quat", "wxyz")
    R = rotation_from_quat_wxyz(q).as_matrix()
    return (
        np.stack([transform(R[k], p[k]) for k in range(len(p))]) if len(p) else np.zeros((0, 4, 4))
    )


def rotation_angle_between_deg(q_a: FloatArray, q_b: FloatArray) -> FloatArray:
    """Angle (deg) of the rotation between attitudes given as quaternions (n, 4)."""
    R = rotation_from_quat_wxyz(q_a).inv() * rotation_from_quat_wxyz(q_b)
    return np.asarray(np.degrees(R.magnitude()))


# ---- single-frame and recorded-approach measurement errors --------------------------------


@dataclass(frozen=True)
class MeasurementErrors:
    """The vision stage's measurements of a run against the truth at the image times."""

    algorithm: str
    frames: int
    ok: int
    time_s: FloatArray  # image times of the frames measured ok
    distance_m: FloatArray  # true R1→R2 distance at those times
    errors: dict[str, FloatArray]  # "r1_r2", "r1_cap": (ok, 6), m and deg

    def summary(self, prefix: str) -> ErrorSummary:
        return ErrorSummary.of(self.errors[prefix])

    def max_abs(self, prefix: str) -> FloatArray:
        e = self.errors[prefix]
        return np.abs(e).max(axis=0) if len(e) else np.full(6, np.nan)


def measurement_errors(
    measurements: Columns, frames: Columns, algorithm: str = ""
) -> MeasurementErrors:
    """Measured − true per frame, for the frames with status ``ok``."""
    need = ["frame", "time", "status"]
    need += [
        f"{p}_{k}_{c}"
        for p, _ in TARGETS
        for k, cs in (("position", "xyz"), ("quat", "wxyz"))
        for c in cs
    ]
    require(measurements, need, "measurements.parquet")
    require(frames, need[:2] + need[3:], "frames.parquet")
    status = np.asarray(measurements["status"]).astype(str)
    ok = status == "ok"
    rows = np.asarray(measurements["frame"], int)[ok]
    index = {int(f): k for k, f in enumerate(np.asarray(frames["frame"], int))}
    missing = [int(f) for f in rows if int(f) not in index]
    if missing:
        raise ArtifactError(f"measurements.parquet: frame {missing[0]} is not in frames.parquet")
    truth_rows = np.array([index[int(f)] for f in rows], int)
    meas_ok = {k: np.asarray(v)[ok] for k, v in measurements.items()}
    truth_at = {k: np.asarray(v)[truth_rows] for k, v in frames.items()}
    errors = {}
    for prefix, _ in TARGETS:
        if len(rows):
            errors[prefix] = pose_errors(transforms(meas_ok, prefix), transforms(truth_at, prefix))
        else:
            errors[prefix] = np.zeros((0, 6))
    distance = (
        np.linalg.norm(vector(truth_at, "r1_r2_position"), axis=1) if len(rows) else np.zeros(0)
    )
    return MeasurementErrors(
        algorithm,
        int(status.size),
        int(ok.sum()),
        np.asarray(measurements["time"], float)[ok],
        distance,
        errors,
    )


def initial_state(
    measurements: Columns | None, frames: Columns
) -> dict[str, tuple[FloatArray, FloatArray]]:
    """Truth and single-frame measurement (both (6,): m, deg) of R1→R2 and R1→Cap at the
    first frame (t = 0, Eqs. 32–35); the measurement is NaN when frame 0 was not measured
    ok (or not measured)."""
    first = {k: np.asarray(v)[:1] for k, v in frames.items()}
    out = {}
    for prefix, _ in TARGETS:
        truth = pose_deg(first, prefix)[0]
        measured = np.full(6, np.nan)
        if measurements is not None and len(measurements["frame"]):
            k = int(np.argmin(np.asarray(measurements["frame"], int)))
            if str(measurements["status"][k]) == "ok":
                row = {c: np.asarray(v)[k : k + 1] for c, v in measurements.items()}
                measured = pose_deg(row, prefix)[0]
                # Same branch of the Euler angles as the truth (ψ near ±180° wraps).
                measured[3:] = truth[3:] + (measured[3:] - truth[3:] + 180.0) % 360.0 - 180.0
        out[prefix] = (truth, measured)
    return out


# ---- closed loop -------------------------------------------------------------------------

TRACKING_COLUMNS = (
    "time",
    *(f"err_position_{c}" for c in "xyz"),
    *(f"err_attitude_{c}" for c in "xyz"),
    *(f"r1_r2_position_{c}" for c in "xyz"),
)


@dataclass(frozen=True)
class TrackingErrors:
    """Navigation estimate − truth of R1→R2 at the GNC steps where an estimate exists."""

    time_s: FloatArray
    position_m: FloatArray  # (n, 3), R1 axes
    attitude_deg: FloatArray  # (n, 3), rotation vector of R_est R_truthᵀ
    distance_m: FloatArray  # (n,), true R1→R2 distance

    def region(self, within_m: float | None = None) -> TrackingErrors:
        keep = np.ones(self.time_s.size, bool) if within_m is None else self.distance_m < within_m
        return TrackingErrors(
            self.time_s[keep], self.position_m[keep], self.attitude_deg[keep], self.distance_m[keep]
        )

    def stats(self) -> dict[str, float]:
        """Max and RMS of the error norms, and the largest component."""
        if self.time_s.size == 0:
            nan = float("nan")
            return dict.fromkeys(
                (
                    "position_max_m",
                    "position_rms_m",
                    "attitude_max_deg",
                    "attitude_rms_deg",
                    "position_axis_max_m",
                    "attitude_axis_max_deg",
                ),
                nan,
            ) | {"samples": 0.0}
        p = np.linalg.norm(self.position_m, axis=1)
        a = np.linalg.norm(self.attitude_deg, axis=1)
        return {
            "samples": float(self.time_s.size),
            "position_max_m": float(p.max()),
            "position_rms_m": float(np.sqrt(np.mean(p**2))),
            "attitude_max_deg": float(a.max()),
            "attitude_rms_deg": float(np.sqrt(np.mean(a**2))),
            "position_axis_max_m": float(np.abs(self.position_m).max()),
            "attitude_axis_max_deg": float(np.abs(self.attitude_deg).max()),
        }


def tracking_errors(closed_loop: Columns) -> TrackingErrors:
    """The tracking errors over the approach (Fig. 17's span, the span of the paper's
    bounds and of ``events.json``'s ``tracking``): from the approach's start, once the
    filter has converged, to the capture's start."""
    require(closed_loop, TRACKING_COLUMNS, "closed_loop.parquet")
    p = vector(closed_loop, "err_position")
    a = vector(closed_loop, "err_attitude")
    keep = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(a), axis=1)
    if "phase" in closed_loop:
        keep &= np.isin(np.asarray(closed_loop["phase"]).astype(str), APPROACH_PHASES)
    d = np.linalg.norm(vector(closed_loop, "r1_r2_position"), axis=1)
    return TrackingErrors(np.asarray(closed_loop["time"], float)[keep], p[keep], a[keep], d[keep])


@dataclass(frozen=True)
class CaptureMetrics:
    """The grasp phase of a closed-loop run (the CP&C-against-separated comparison).

    The capture runs from ``capture_started_s`` to ``captured_s`` (or the end of the run):
    the end-effector error is |Σ_E relative to Σ_Cap| at its end; the base disturbance is
    the largest change of the base's position (Σ_O2) and attitude over it.
    """

    planner: str
    capture_started_s: float | None
    captured_s: float | None
    ee_position_error_m: float | None
    ee_attitude_error_deg: float | None
    base_position_disturbance_m: float | None
    base_attitude_disturbance_deg: float | None
    min_clearance_m: float | None

    @property
    def time_to_capture_s(self) -> float | None:
        if self.capture_started_s is None or self.captured_s is None:
            return None
        return self.captured_s - self.capture_started_s


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def capture_metrics(closed_loop: Columns, events: Mapping[str, Any] | None) -> CaptureMetrics:
    events = events or {}
    require(
        closed_loop,
        [
            "time",
            "phase",
            *(f"ee_cap_position_{c}" for c in "xyz"),
            *(f"ee_cap_attitude_{c}" for c in "xyz"),
            *(f"base_position_{c}" for c in "xyz"),
            *(f"base_quat_{c}" for c in "wxyz"),
        ],
        "closed_loop.parquet",
    )
    t = np.asarray(closed_loop["time"], float)
    phase = np.asarray(closed_loop["phase"]).astype(str)
    start = _number(events.get("capture_started_s"))
    if start is None and np.any(phase == "capture"):
        start = float(t[np.argmax(phase == "capture")])
    end = _number(events.get("captured_s"))
    planner = str(events.get("planner", ""))
    clearance = _number(events.get("min_clearance_m"))
    if start is None:
        return CaptureMetrics(planner, None, end, None, None, None, None, clearance)
    window = (t >= start - 1e-9) & (t <= (end if end is not None else t[-1]) + 1e-9)
    if not window.any():
        return CaptureMetrics(planner, start, end, None, None, None, None, clearance)
    rows = np.flatnonzero(window)
    last = rows[-1]
    ee_p = np.linalg.norm(vector(closed_loop, "ee_cap_position")[last])
    ee_a = np.linalg.norm(vector(closed_loop, "ee_cap_attitude")[last])
    base_p = vector(closed_loop, "base_position")[rows]
    base_q = vector(closed_loop, "base_quat", "wxyz")[rows]
    dp = float(np.linalg.norm(base_p - base_p[0], axis=1).max())
    da = float(rotation_angle_between_deg(np.repeat(base_q[:1], len(rows), axis=0), base_q).max())
    return CaptureMetrics(
        planner,
        start,
        end,
        float(ee_p) if np.isfinite(ee_p) else None,
        float(ee_a) if np.isfinite(ee_a) else None,
        dp,
        da,
        clearance,
    )


def event_times(events: Mapping[str, Any] | None) -> dict[str, float]:
    """The events worth a line on a time axis: name → time (s), those that happened."""
    names = {
        "reached_desired_pose_s": "desired pose reached",
        "capture_started_s": "capture started",
        "captured_s": "captured",
    }
    out: dict[str, float] = {}
    for key, label in names.items():
        value = _number((events or {}).get(key))
        if value is not None and label not in out:
            out[label] = value
    return out
