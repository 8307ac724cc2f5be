"""The single-run report: its page's sections, the tables and figures in each.

``build_report`` reads a ``RunData`` (``capturekit.report.run_data``) and the views the
stage rendered with the mission's renderer (``ExternalViews``: the report draws, it does not
render) and writes into a ``ReportFiles`` folder.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from capturekit import __version__
from capturekit.core.spatial.frames import FloatArray
from capturekit.io import catalog
from capturekit.report import figures as figs
from capturekit.report.folder import ReportFiles
from capturekit.report.metrics import (
    TrackingErrors,
    capture_metrics,
    initial_state,
    measurement_errors,
    tracking_errors,
)
from capturekit.report.page import Page, Section
from capturekit.report.run_data import RunData, desired_pose
from capturekit.report.tables import (
    Table,
    bench_table,
    capture_table,
    events_table,
    initial_state_table,
    manifest_tables,
    measurement_error_table,
    tracking_error_table,
)

# The pictures stage's images of the paper's steps (Figs. 8–12), in the paper's order.
STEP_PICTURES = (
    ("noisy", "Fig. 8: the noisy image of the left camera"),
    ("filtered", "Fig. 9: the left image after median filtering"),
    ("edges", "Fig. 10: the edges detected by the Canny algorithm"),
    ("lines", "The Hough lines (between Figs. 10 and 11)"),
    ("support", "Fig. 11: the recognised solar-panel support"),
    ("features", "Fig. 12: the feature points P1–P6"),
)


@dataclass(frozen=True)
class Snapshot:
    time_s: float
    title: str


def snapshot_times(run: RunData, published: Mapping[str, Any]) -> list[Snapshot]:
    """Figs. 20–22: t = 43.25 s, the reached-pose time and the capture time, each the last
    time available when the run does not reach it."""
    t = np.asarray(run.states()["time"], float)
    t_end = float(t[-1])
    ev = run.events
    wanted = (
        (published["closed_loop"]["snapshot_s"], "t = {t:.2f} s (Fig. 20)", "reached"),
        (
            ev.reached_desired_pose_s if ev else None,
            "desired pose reached, t = {t:.2f} s (Fig. 21)",
            "desired pose not reached",
        ),
        (ev.captured_s if ev else None, "captured, t = {t:.2f} s (Fig. 22)", "no capture"),
    )
    out = []
    for value, title, missing in wanted:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if 0.0 <= value <= t_end:
                out.append(Snapshot(float(value), title.format(t=float(value))))
                continue
            why = f"the run ends before {value:g} s"
        else:
            why = "no events.json: the closed loop was not run" if run.events is None else missing
        out.append(Snapshot(t_end, f"t = {t_end:.2f} s, the end of the run ({why})"))
    return out


@dataclass(frozen=True)
class ExternalViews:
    """What the stage rendered for the report: the snapshots of Figs. 20–22 (one per
    ``snapshot_times`` entry), the animation's frames and their times, and Fig. 7's clean
    left image of frame 0 (None without frames or truth). Images are 8-bit arrays."""

    snapshots: tuple[Snapshot, ...]
    snapshot_images: tuple[np.ndarray, ...]
    snapshot_pngs: tuple[bytes, ...]  # the same, PNG-encoded by the stage
    animation_frames: tuple[np.ndarray, ...]
    animation_times_s: tuple[float, ...]
    clean_left: np.ndarray | None
    animation_hz: float  # rendered frames per simulated second
    animation_speedup: float  # the GIF plays this many times faster than real time


def _draws(rows: list[dict[str, str]] | None) -> dict[str, tuple[int, dict[str, FloatArray]]]:
    """bench/initial.csv: RMS error per algorithm over the noise draws of the first image."""
    out: dict[str, tuple[int, dict[str, FloatArray]]] = {}
    axes = ("x", "y", "z", "psi1", "psi2", "psi3")
    for r in rows or []:
        rms = {
            prefix: np.array([float(r[f"{key}_{a}_rms"]) for a in axes])
            for prefix, key in (("r1_r2", "r2"), ("r1_cap", "cap"))
        }
        out[r["algorithm"]] = (int(r["frames"]), rms)
    return out


def _figure_pictures(out: ReportFiles, run: RunData, section: Section) -> None:
    figures = catalog.FIGURES_DIR.under(run.run_dir)
    found = [(n, c) for n, c in STEP_PICTURES if (figures / f"steps_{n}.png").exists()]
    entry = run.manifest.get("stages", {}).get("pictures", {})
    if not found:
        section.text("The pictures stage has not run: no `figures/steps_*.png` in the run folder.")
        return
    frame = entry.get("frame", 0)
    if entry.get("status") == "not_recognised":
        section.text(f"The support was not recognised on frame {frame}: {entry.get('detail', '')}.")
    for name, caption in found:
        section.image(
            out.copy(figures / f"steps_{name}.png", f"steps_{name}.png"),
            f"{caption} (frame {frame}).",
            48,
        )
    if (figures / "steps_overview.png").exists():
        section.image(
            out.copy(figures / "steps_overview.png", "steps_overview.png"),
            "The steps in one picture.",
        )


def _glance_table(
    run: RunData,
    published: Mapping[str, Any],
    init: Mapping[str, tuple[FloatArray, FloatArray]] | None,
    tracking: TrackingErrors | None,
) -> Table:
    rows: list[tuple[Any, ...]] = []
    pe = published["initial_error"]
    if init is not None:
        truth, meas = init["r1_r2"]
        err = truth - meas
        rows.append(
            (
                "initial R1→R2 position error, |truth − measured| (m)",
                float(np.linalg.norm(pe["r1_r2_position"])),
                float(np.linalg.norm(err[:3])),
            )
        )
        rows.append(
            (
                "initial R1→R2 attitude error, largest |component| (°)",
                float(np.max(np.abs(pe["r1_r2_attitude_deg"]))),
                float(np.max(np.abs(err[3:]))),
            )
        )
    cl = published["closed_loop"]
    ev = run.events
    rows.append(
        (
            "desired pose reached (s)",
            float(cl["reached_desired_pose_s"]),
            ev.reached_desired_pose_s if ev else None,
        )
    )
    rows.append(("captured (s)", float(cl["captured_s"]), ev.captured_s if ev else None))
    if tracking is not None:
        s, near = tracking.stats(), tracking.region(float(cl["within_distance_m"])).stats()
        rows.append(
            (
                "tracking error over the approach, largest position component (m)",
                float(cl["tracking_error_position_max"]),
                s["position_axis_max_m"],
            )
        )
        rows.append(
            (
                "tracking error over the approach, largest attitude component (°)",
                float(cl["tracking_error_attitude_max_deg"]),
                s["attitude_axis_max_deg"],
            )
        )
        rows.append(
            (
                f"the same closer than {cl['within_distance_m']:g} m, position (m)",
                float(cl["tracking_error_position_max_within_2m"]),
                near["position_axis_max_m"],
            )
        )
        rows.append(
            (
                f"the same closer than {cl['within_distance_m']:g} m, attitude (°)",
                float(cl["tracking_error_attitude_max_within_2m_deg"]),
                near["attitude_axis_max_deg"],
            )
        )
    if ev is not None:
        rows.append(("propellant used (kg)", None, ev.propellant_kg))
    return Table("at_a_glance", "At a glance", ("", "paper", "this run"), tuple(rows), digits=4)


def _initial_state_section(
    page: Page,
    out: ReportFiles,
    run: RunData,
    published: Mapping[str, Any],
    init: Mapping[str, tuple[FloatArray, FloatArray]] | None,
) -> None:
    s = page.section("The initial state (Eqs. 32–37)")
    if init is None:
        s.text("No frames.parquet: the render stage has not run.")
    else:
        if run.measurements is None:
            s.text(
                "No measurements.parquet: the measure stage has not run; only the truth is shown."
            )
        out.table(
            s, initial_state_table(published, init, run.algorithm or "—", _draws(run.bench_initial))
        )


def _closed_loop_section(
    page: Page,
    out: ReportFiles,
    run: RunData,
    published: Mapping[str, Any],
    tracking: TrackingErrors | None,
) -> None:
    cl_events = [run.events_dict]
    s = page.section("Closed loop (Figs. 16–19)")
    if run.closed_loop is not None and tracking is not None:
        cl = [(run.label, run.closed_loop)]
        s.image(
            out.figure("fig16_pose_tracking", figs.pose_tracking(cl, cl_events)),
            "Fig. 16: R1→R2 over the mission: truth, navigation estimate, vision "
            "measurements and guidance reference.",
        )
        s.image(
            out.figure(
                "fig17_tracking_errors",
                figs.tracking_errors([(run.label, tracking)], published, cl_events),
            ),
            "Fig. 17: tracking errors, estimate − truth, with the paper's bounds.",
        )
        out.table(s, tracking_error_table([(run.label, tracking)], published))
        s.image(
            out.figure("fig18_joint_angles", figs.joint_angles(cl, cl_events)),
            "Fig. 18: the joint angles (command dashed).",
        )
        s.image(
            out.figure("fig19_ee_capture", figs.ee_capture_pose(cl, cl_events)),
            "Fig. 19: the end-effector's pose relative to the capture frame during the capture.",
        )
    else:
        s.text(
            "The closed loop was not run: the run folder has no closed_loop.parquet "
            "(`capturekit replay`), so Figs. 16–19 (navigation estimate, tracking errors, the "
            "capture) are not available. The ground truth of the approach flown with ideal "
            "feedback (`capturekit simulate`) is shown instead."
        )
        if run.truth is not None:
            truth = [(run.label, run.truth)]
            s.image(
                out.figure("approach_truth", figs.approach(truth, desired_pose(run.scenario))),
                "The ground-truth approach: R1→R2 from truth.parquet, with the desired "
                "rendezvous pose of Eq. 49.",
            )
            s.image(
                out.figure(
                    "joint_angles_truth",
                    figs.joint_angles(truth, title="Joint angles, ground truth (truth.parquet)"),
                ),
                "The joint angles of the ground-truth run.",
            )


def _events_section(
    page: Page, out: ReportFiles, run: RunData, published: Mapping[str, Any]
) -> None:
    cl_events = [run.events_dict]
    s = page.section("Events, the capture and propellant")
    if run.events is None:
        s.text(
            "No events.json: the closed loop was not run, so there are no mission events, "
            "no capture and no propellant figure."
        )
    else:
        out.table(s, events_table([(run.label, run.events)], published))
    if run.closed_loop is not None:
        out.table(
            s, capture_table([(run.label, capture_metrics(run.closed_loop, run.events_dict))])
        )
        s.text(
            "CP&C against separated needs two runs that differ by `--planner`: "
            "`capturekit report --compare RUN_CPC RUN_SEPARATED`."
        )
        if "propellant_kg" in run.closed_loop:
            s.image(
                out.figure(
                    "propellant", figs.propellant([(run.label, run.closed_loop)], cl_events)
                ),
                "Propellant used over the closed loop.",
            )


def _vision_steps_section(
    page: Page, out: ReportFiles, run: RunData, views: ExternalViews | None
) -> None:
    s = page.section("The vision steps on one frame (Figs. 7–12)")
    if views is not None and views.clean_left is not None:
        fig = figs.new_figure(5.0, 5.2)
        ax = fig.subplots()
        ax.imshow(views.clean_left, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax.set_title("Emulated left image, frame 0, before noise")
        ax.set_xticks([])
        ax.set_yticks([])
        s.image(
            out.figure("fig07_left_image", fig),
            "Fig. 7: the emulated left image (512×512), rendered clean at frame 0.",
            48,
        )
    _figure_pictures(out, run, s)


def _snapshots_section(page: Page, out: ReportFiles, views: ExternalViews | None) -> None:
    s = page.section("Snapshots from outside (Figs. 20–22)")
    if views is None:
        s.text("Nothing to render: no truth.parquet.")
    else:
        snaps = views.snapshots
        for k, png in enumerate(views.snapshot_pngs):
            out.bytes(f"snapshot_{k + 1}.png", png)
        s.image(
            out.figure(
                "fig20_22_snapshots",
                figs.snapshots(list(views.snapshot_images), [x.title for x in snaps]),
            ),
            "Figs. 20–22: the scene from a fixed camera beside it (the mission's renderer): "
            + "; ".join(f"{k + 1}. {x.title}" for k, x in enumerate(snaps))
            + ". Each is also a PNG: snapshot_1.png … snapshot_3.png.",
        )
        from capturekit.report.animation import gif_bytes

        hz, speedup = views.animation_hz, views.animation_speedup
        frame_ms = max(20, round(1000.0 / (hz * speedup)))
        anim, anim_t = list(views.animation_frames), views.animation_times_s
        gif = gif_bytes(anim, [f"t = {t:6.2f} s" for t in anim_t], frame_ms)
        s.image(
            out.bytes("mission.gif", gif),
            f"The mission, {hz:g} frames per simulated second, played "
            f"{speedup:g}× faster than real time.",
        )


def _vision_section(page: Page, out: ReportFiles, run: RunData) -> None:
    s = page.section("Vision over the recorded approach")
    if run.measurements is not None and run.frames is not None:
        m = measurement_errors(run.measurements, run.frames, run.algorithm)
        out.table(s, measurement_error_table([(run.label, m)]))
        if m.ok:
            s.image(
                out.figure("measurement_errors", figs.measurement_errors([(run.label, m)])),
                "Measured − true of every recorded stereo pair measured ok.",
            )
    else:
        s.text("No measurements.parquet: the measure stage has not run.")
    if run.bench_vision is not None:
        out.table(s, bench_table(run.bench_vision))
    else:
        s.text("No bench/vision.csv: `capturekit bench vision` has not run.")


def _manifest_section(page: Page, out: ReportFiles, run: RunData) -> None:
    s = page.section("Manifest")
    s.text(
        f"manifest.json of the run: scenario {run.manifest.get('scenario', '—')}, seed "
        f"{run.manifest.get('seed', '—')}, scenario SHA-256 "
        f"`{run.manifest.get('scenario_sha256', '—')}`."
    )
    for t in manifest_tables(run.manifest):
        out.table(s, t)


def build_report(
    run: RunData, published: Mapping[str, Any], views: ExternalViews | None, out: ReportFiles
) -> Page:
    """The run's report page beside the paper's values (``published``), its figures and
    tables written into ``out``; ``views`` None when there was nothing to render."""
    sc = run.scenario
    name = sc.scenario.name if sc else str(run.manifest.get("scenario", "?"))
    digest = sc.digest() if sc else str(run.manifest.get("scenario_sha256", ""))
    seed = sc.seed if sc else run.manifest.get("seed")
    page = Page(
        f"capturekit report: {name}",
        f"Run folder `{run.run_dir}`: scenario {name} (SHA-256 {digest[:12]}…), seed {seed}, "
        f"capturekit {__version__}. Regenerate with `capturekit report --run {run.run_dir}`; "
        "the paper's values are from `data/paper2010-published.toml`.",
    )
    init = initial_state(run.measurements, run.frames) if run.frames is not None else None
    tracking = tracking_errors(run.closed_loop) if run.closed_loop is not None else None

    out.table(page.section("Summary"), _glance_table(run, published, init, tracking))
    _initial_state_section(page, out, run, published, init)
    _closed_loop_section(page, out, run, published, tracking)
    _events_section(page, out, run, published)
    _vision_steps_section(page, out, run, views)
    _snapshots_section(page, out, views)
    _vision_section(page, out, run)
    _manifest_section(page, out, run)
    return page
