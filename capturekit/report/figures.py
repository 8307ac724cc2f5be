"""The report's figures (Figs. 16–22 equivalents and more), as matplotlib Figures.

Figures are built without pyplot (no global backend switch, Agg renders the PNGs), from
columns of the run's tables. Each takes a list of ``(label, data)`` runs: one run is drawn
per axis component, several runs are overlaid (as norms where components would clutter).
"""

from __future__ import annotations

import io
import textwrap
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from capturekit.report.metrics import (
    AXIS_LABELS,
    Columns,
    MeasurementErrors,
    TrackingErrors,
    event_times,
    joints,
    pose_deg,
    require,
    vector,
)

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

TIME_LABEL = "t (s)"
POSE_LABELS = ("x (m)", "y (m)", "z (m)", "ψ1 (°)", "ψ2 (°)", "ψ3 (°)")
COMPONENT_COLOURS = ("C0", "C1", "C2")
EVENT_STYLES = {"desired pose reached": ":", "capture started": "-.", "captured": "--"}
EVENT_COLOURS = {"desired pose reached": "C2", "capture started": "C4", "captured": "C3"}
BOUND_COLOUR = "0.45"
_DPI = 110

Events = Sequence[Mapping[str, Any] | None]


def new_figure(width: float = 11.0, height: float = 6.0) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=_DPI, layout="constrained")


def png_bytes(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return buf.getvalue()


def _run_colour(k: int) -> str:
    return f"C{k % 10}"


def _mark_events(axes: Sequence[Axes], events: Events, several: bool) -> None:
    """A vertical line per event of each run (desired pose reached, capture, grasp)."""
    for k, ev in enumerate(events):
        for name, t in event_times(ev).items():
            for i, ax in enumerate(axes):
                ax.axvline(
                    t,
                    color=_run_colour(k) if several else EVENT_COLOURS[name],
                    ls=EVENT_STYLES[name],
                    lw=0.9,
                    label=name if i == 0 and k == 0 else None,
                )


def _grid(fig: Figure, rows: int, cols: int) -> list[Axes]:
    axs = fig.subplots(rows, cols, sharex=True, squeeze=False)
    out = [ax for row in axs for ax in row]
    for ax in out:
        ax.grid(True, lw=0.4, alpha=0.5)
    for ax in axs[-1]:
        ax.set_xlabel(TIME_LABEL)
    return out


def _legend(ax: Axes, **kw: Any) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, **kw)


def _pose_columns(prefix: str) -> list[str]:
    return [f"{prefix}_position_{c}" for c in "xyz"] + [f"{prefix}_quat_{c}" for c in "wxyz"]


def pose_tracking(runs: Sequence[tuple[str, Columns]], events: Events = ()) -> Figure:
    """Fig. 16: R1→R2 (position, Z-Y-X attitude) over the mission: truth, the navigation
    estimate, the vision measurements fused in and the guidance reference."""
    fig = new_figure(12.0, 6.5)
    axes = _grid(fig, 2, 3)
    several = len(runs) > 1
    for k, (label, cl) in enumerate(runs):
        require(
            cl,
            ["time", *_pose_columns("r1_r2"), *_pose_columns("est_r1_r2")],
            "closed_loop.parquet",
        )
        t = np.asarray(cl["time"], float)
        truth, est = pose_deg(cl, "r1_r2"), pose_deg(cl, "est_r1_r2")
        ref = pose_deg(cl, "ref_r1_r2") if "ref_r1_r2_position_x" in cl else None
        meas = None
        if "meas_time" in cl and "meas_r1_r2_position_x" in cl:
            mt = np.asarray(cl["meas_time"], float)
            keep = np.isfinite(mt)
            meas = (mt[keep], pose_deg(cl, "meas_r1_r2")[keep])
        for i, ax in enumerate(axes):
            first = i == 0
            if several:
                c = _run_colour(k)
                ax.plot(t, truth[:, i], color=c, lw=1.2, label=f"{label} truth" if first else None)
                ax.plot(
                    t,
                    est[:, i],
                    color=c,
                    lw=0.9,
                    ls="--",
                    label=f"{label} estimate" if first else None,
                )
                continue
            if meas is not None:
                ax.plot(
                    meas[0],
                    meas[1][:, i],
                    ".",
                    color="C1",
                    ms=2.5,
                    label="measurement" if first else None,
                )
            ax.plot(t, truth[:, i], color="k", lw=1.2, label="truth" if first else None)
            ax.plot(t, est[:, i], color="C0", lw=1.0, ls="--", label="estimate" if first else None)
            if ref is not None:
                ax.plot(
                    t, ref[:, i], color="C2", lw=0.9, ls=":", label="reference" if first else None
                )
    for ax, lab in zip(axes, POSE_LABELS, strict=True):
        ax.set_ylabel(lab)
    _mark_events(axes, events, several)
    _legend(axes[0])
    fig.suptitle("Pose tracking of R1→R2 (Fig. 16)")
    return fig


def tracking_errors(
    runs: Sequence[tuple[str, TrackingErrors]],
    published: Mapping[str, Any],
    events: Events = (),
) -> Figure:
    """Fig. 17: navigation estimate − truth of R1→R2, with the paper's bounds."""
    cl = published["closed_loop"]
    fig = new_figure(11.0, 6.0)
    ax_p, ax_a = fig.subplots(2, 1, sharex=True)
    several = len(runs) > 1
    for k, (label, e) in enumerate(runs):
        if several:
            c = _run_colour(k)
            ax_p.plot(e.time_s, np.linalg.norm(e.position_m, axis=1), color=c, lw=1.0, label=label)
            ax_a.plot(
                e.time_s, np.linalg.norm(e.attitude_deg, axis=1), color=c, lw=1.0, label=label
            )
            continue
        for j, c in enumerate("xyz"):
            ax_p.plot(e.time_s, e.position_m[:, j], color=COMPONENT_COLOURS[j], lw=0.9, label=c)
            ax_a.plot(e.time_s, e.attitude_deg[:, j], color=COMPONENT_COLOURS[j], lw=0.9, label=c)
    within = float(cl["within_distance_m"])
    for ax, bound, near in (
        (ax_p, cl["tracking_error_position_max"], cl["tracking_error_position_max_within_2m"]),
        (
            ax_a,
            cl["tracking_error_attitude_max_deg"],
            cl["tracking_error_attitude_max_within_2m_deg"],
        ),
    ):
        for sign in (1.0, -1.0) if not several else (1.0,):
            ax.axhline(
                sign * bound,
                color=BOUND_COLOUR,
                ls="--",
                lw=0.8,
                label="paper bound" if sign > 0 else None,
            )
        close = [e.time_s[e.distance_m < within] for _, e in runs]
        starts = [float(t[0]) for t in close if t.size]
        if starts:
            t0 = min(starts)
            t1 = max(float(e.time_s[-1]) for _, e in runs if e.time_s.size)
            for sign in (1.0, -1.0) if not several else (1.0,):
                ax.hlines(
                    sign * near,
                    t0,
                    t1,
                    color=BOUND_COLOUR,
                    ls=(0, (1, 3)),
                    lw=0.9,
                    label=f"paper bound, < {within:g} m" if sign > 0 else None,
                )
        ax.grid(True, lw=0.4, alpha=0.5)
    ax_p.set_ylabel("|position error| (m)" if several else "position error (m)")
    ax_a.set_ylabel("|attitude error| (°)" if several else "attitude error (°)")
    ax_a.set_xlabel(TIME_LABEL)
    _mark_events([ax_p, ax_a], events, several)
    _legend(ax_p, ncol=3)
    _legend(ax_a, ncol=3)
    fig.suptitle("Tracking errors of R1→R2, estimate − truth (Fig. 17)")
    return fig


def joint_angles(
    runs: Sequence[tuple[str, Columns]], events: Events = (), title: str = "Joint angles (Fig. 18)"
) -> Figure:
    """Fig. 18: θ1 … θ6 (truth; the planner's command dashed where the table has it)."""
    fig = new_figure(12.0, 6.0)
    axes = _grid(fig, 2, 3)
    several = len(runs) > 1
    for k, (label, cols) in enumerate(runs):
        require(cols, ["time", *(f"joint_angle_{j}" for j in range(1, 7))], "joint angles")
        t = np.asarray(cols["time"], float)
        theta = np.degrees(joints(cols))
        cmd = np.degrees(joints(cols, "joint_command")) if "joint_command_1" in cols else None
        c = _run_colour(k) if several else "C0"
        for j, ax in enumerate(axes):
            first = j == 0
            ax.plot(
                t,
                theta[:, j],
                color=c,
                lw=1.1,
                label=(f"{label} " if several else "") + "joint angle" if first else None,
            )
            if cmd is not None and np.isfinite(cmd[:, j]).any():
                ax.plot(
                    t,
                    cmd[:, j],
                    color=c,
                    lw=0.8,
                    ls="--",
                    label=(f"{label} " if several else "") + "command" if first else None,
                )
            ax.set_ylabel(f"θ{j + 1} (°)")
    _mark_events(axes, events, several)
    _legend(axes[0])
    fig.suptitle(title)
    return fig


def ee_capture_pose(runs: Sequence[tuple[str, Columns]], events: Events = ()) -> Figure:
    """Fig. 19: the end-effector's pose relative to the capture frame Σ_Cap during the
    capture (from its start, where the events give it)."""
    fig = new_figure(11.0, 6.0)
    ax_p, ax_a = fig.subplots(2, 1, sharex=True)
    several = len(runs) > 1
    for k, (label, cl) in enumerate(runs):
        require(
            cl,
            ["time", *(f"ee_cap_{q}_{c}" for q in ("position", "attitude") for c in "xyz")],
            "closed_loop.parquet",
        )
        t = np.asarray(cl["time"], float)
        p, a = vector(cl, "ee_cap_position"), vector(cl, "ee_cap_attitude")
        ev = events[k] if k < len(events) else None
        start = event_times(ev).get("capture started")
        keep = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(a), axis=1)
        if start is not None:
            keep &= t >= start - 1e-9
        if several:
            c = _run_colour(k)
            ax_p.plot(t[keep], np.linalg.norm(p[keep], axis=1), color=c, lw=1.0, label=label)
            ax_a.plot(t[keep], np.linalg.norm(a[keep], axis=1), color=c, lw=1.0, label=label)
            continue
        for j, c in enumerate("xyz"):
            ax_p.plot(t[keep], p[keep, j], color=COMPONENT_COLOURS[j], lw=1.0, label=c)
            ax_a.plot(t[keep], a[keep, j], color=COMPONENT_COLOURS[j], lw=1.0, label=c)
    for ax in (ax_p, ax_a):
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.grid(True, lw=0.4, alpha=0.5)
    ax_p.set_ylabel(
        "|Σ_E − grasp pose| position (m)" if several else "Σ_E − grasp pose, Σ_Cap axes (m)"
    )
    ax_a.set_ylabel("|rotation| (°)" if several else "rotation from the grasp pose (°)")
    ax_a.set_xlabel(TIME_LABEL)
    _mark_events([ax_p, ax_a], events, several)
    _legend(ax_p, ncol=3)
    fig.suptitle("End-effector pose relative to the capture point (Fig. 19)")
    return fig


def approach(
    runs: Sequence[tuple[str, Columns]],
    desired: tuple[Sequence[float], Sequence[float]] | None = None,
) -> Figure:
    """The ground-truth approach: R1→R2 over the run (truth.parquet), with the desired
    rendezvous pose of Eq. 49."""
    fig = new_figure(12.0, 6.0)
    axes = _grid(fig, 2, 3)
    several = len(runs) > 1
    for k, (label, cols) in enumerate(runs):
        require(cols, ["time", *_pose_columns("r1_r2")], "truth.parquet")
        t = np.asarray(cols["time"], float)
        pose = pose_deg(cols, "r1_r2")
        for i, ax in enumerate(axes):
            ax.plot(
                t,
                pose[:, i],
                color=_run_colour(k) if several else "k",
                lw=1.1,
                label=(label if several else "truth") if i == 0 else None,
            )
    if desired is not None:
        target = [*desired[0], *desired[1]]
        for i, ax in enumerate(axes):
            ax.axhline(
                target[i], color="C3", ls="--", lw=0.8, label="desired (Eq. 49)" if i == 0 else None
            )
    for ax, lab in zip(axes, POSE_LABELS, strict=True):
        ax.set_ylabel(lab)
    _legend(axes[0])
    fig.suptitle("Ground-truth approach: R1→R2 (truth.parquet)")
    return fig


def measurement_errors(runs: Sequence[tuple[str, MeasurementErrors]]) -> Figure:
    """Vision measurement − truth over the recorded approach, R1→R2 and R1→Cap."""
    fig = new_figure(12.0, 6.0)
    axs = fig.subplots(2, 2, sharex=True)
    several = len(runs) > 1
    for col, (prefix, name) in enumerate((("r1_r2", "R1→R2"), ("r1_cap", "R1→Cap"))):
        ax_p, ax_a = axs[0][col], axs[1][col]
        for k, (label, m) in enumerate(runs):
            e = m.errors[prefix]
            if several:
                c = _run_colour(k)
                ax_p.plot(
                    m.time_s,
                    1000.0 * np.linalg.norm(e[:, :3], axis=1),
                    color=c,
                    lw=0.9,
                    label=label,
                )
                ax_a.plot(m.time_s, np.abs(e[:, 3:]).max(axis=1), color=c, lw=0.9, label=label)
                continue
            for j in range(3):
                ax_p.plot(
                    m.time_s,
                    1000.0 * e[:, j],
                    color=COMPONENT_COLOURS[j],
                    lw=0.8,
                    label=AXIS_LABELS[j],
                )
                ax_a.plot(
                    m.time_s,
                    e[:, 3 + j],
                    color=COMPONENT_COLOURS[j],
                    lw=0.8,
                    label=AXIS_LABELS[3 + j],
                )
        ax_p.set_title(name, fontsize=10)
        ax_p.set_ylabel("|position error| (mm)" if several else "position error (mm)")
        ax_a.set_ylabel("largest |angle error| (°)" if several else "Z-Y-X angle error (°)")
        ax_a.set_xlabel(TIME_LABEL)
        for ax in (ax_p, ax_a):
            ax.grid(True, lw=0.4, alpha=0.5)
            _legend(ax, ncol=3)
    fig.suptitle("Vision measurement errors over the recorded approach (measured − true)")
    return fig


def propellant(runs: Sequence[tuple[str, Columns]], events: Events = ()) -> Figure:
    """Propellant used over the closed loop."""
    fig = new_figure(8.0, 3.6)
    ax = fig.subplots()
    several = len(runs) > 1
    for k, (label, cl) in enumerate(runs):
        require(cl, ["time", "propellant_kg"], "closed_loop.parquet")
        ax.plot(
            np.asarray(cl["time"], float),
            np.asarray(cl["propellant_kg"], float),
            color=_run_colour(k),
            lw=1.1,
            label=label,
        )
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("propellant used (kg)")
    ax.grid(True, lw=0.4, alpha=0.5)
    _mark_events([ax], events, several)
    _legend(ax)
    fig.suptitle("Propellant")
    return fig


def snapshots(images: Sequence[np.ndarray], titles: Sequence[str]) -> Figure:
    """Figs. 20–22: the scene from an external viewpoint at a few instants."""
    n = len(images)
    h, w = images[0].shape[:2]
    fig = new_figure(4.2 * n, 4.2 * h / w + 0.6)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, img, title in zip(axes, images, titles, strict=True):
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="antialiased")
        ax.set_title("\n".join(textwrap.wrap(title, 48)), fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("The mission from an external viewpoint (Figs. 20–22)")
    return fig
