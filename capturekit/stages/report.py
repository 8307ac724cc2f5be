"""Stage ``report``: a run's results beside the paper's, and two runs side by side.

``report(ReportConfig(run_dir))`` reads what the run folder holds and writes
``run_dir/report/``: ``index.html`` (self-contained: images are PNG and GIF files beside
it, no script, nothing from the network), ``report.md`` (the same content), the figures as
PNG and the tables as CSV. What a stage did not produce is said in the report (the closed
loop not run, no vision benchmark …) instead of failing; only ``truth.parquet`` is needed.

``compare(CompareConfig(run_a, run_b))`` writes the same kind of folder for two runs:
events (CP&C against separated when the runs differ by their planner), tracking and
measurement error tables, overlaid figures.

Snapshots (Figs. 20–22) and the mission's animation are rendered with the mission's own
renderer from a fixed external viewpoint (``core.camera.viewpoint``) beside the scene.
"""

from __future__ import annotations

import csv
import logging
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from capturekit import __version__
from capturekit.core.camera.noise import quantize
from capturekit.core.camera.pinhole import PinholeCamera
from capturekit.core.camera.viewpoint import external_viewpoint
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.events import MissionEvents
from capturekit.core.mission.scene import scene_state_from_columns
from capturekit.core.spatial.frames import FloatArray
from capturekit.core.spatial.geometry import support_centre_triangle
from capturekit.errors import ArtifactError
from capturekit.io.atomic import atomic_path
from capturekit.io.events import read_events
from capturekit.io.manifest import MANIFEST, read_manifest, record_stage
from capturekit.io.parquet import TRUTH_SCHEMA, read_table
from capturekit.io.published import read_published
from capturekit.io.scenario_file import load_scenario
from capturekit.report import figures as figs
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
from capturekit.report.page import Page, Section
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

if TYPE_CHECKING:
    from matplotlib.figure import Figure

log = logging.getLogger(__name__)

REPORT_DIR = "report"
CLOSED_LOOP_PARQUET = "closed_loop.parquet"
CLOSED_LOOP_SCHEMA = "capturekit.closed_loop/1"
EVENTS_JSON = "events.json"
FRAMES_SCHEMA = "capturekit.frames/1"
MEASUREMENTS_SCHEMA = "capturekit.measurements/1"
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
class ReportConfig:
    """Inputs of ``report``."""

    run_dir: Path
    scenario: Scenario | None = None  # default: the run's scenario.toml
    out_dir: Path | None = None  # default: run_dir / "report"
    animation_hz: float = 2.0  # rendered frames per simulated second
    animation_speedup: float = 10.0  # the GIF plays this many times faster than real time
    snapshot_size_px: tuple[int, int] = (800, 600)
    animation_size_px: tuple[int, int] = (480, 360)
    external_fov_deg: float = 40.0
    quiet: bool = False


@dataclass(frozen=True)
class CompareConfig:
    """Inputs of ``compare``: two run folders and where the comparison goes."""

    run_a: Path
    run_b: Path
    out_dir: Path | None = None  # default: beside run_a, compare-A-B


@dataclass(frozen=True)
class ReportResult:
    out_dir: Path
    files: tuple[str, ...]  # written, relative to out_dir
    closed_loop: bool
    wall_time_s: float

    @property
    def index_path(self) -> Path:
        return self.out_dir / "index.html"

    @property
    def markdown_path(self) -> Path:
        return self.out_dir / "report.md"


# ---- reading a run ------------------------------------------------------------------------


@dataclass(frozen=True)
class RunData:
    """Everything a report reads from a run folder; None where a stage has not run."""

    run_dir: Path
    label: str
    manifest: dict[str, Any]
    scenario: Scenario | None
    truth: dict[str, np.ndarray] | None
    frames: dict[str, np.ndarray] | None
    measurements: dict[str, np.ndarray] | None
    measurements_meta: dict[str, Any]
    closed_loop: dict[str, np.ndarray] | None
    events: MissionEvents | None
    bench_vision: list[dict[str, str]] | None
    bench_initial: list[dict[str, str]] | None

    @property
    def events_dict(self) -> dict[str, Any] | None:
        """The events in events.json's layout, for the figures that read it so."""
        return None if self.events is None else self.events.to_dict()

    @property
    def algorithm(self) -> str:
        return str(self.measurements_meta.get("algorithm", ""))

    def states(self) -> dict[str, np.ndarray]:
        """The table the scene is drawn from: the closed loop if it ran, else the truth."""
        if self.closed_loop is not None:
            return self.closed_loop
        if self.truth is None:
            raise ArtifactError(f"{self.run_dir / 'truth.parquet'}: not found")
        return self.truth


def _check_run_folder(run_dir: Path) -> None:
    if not run_dir.exists():
        raise ArtifactError(f"{run_dir}: run folder not found")
    if not run_dir.is_dir():
        raise ArtifactError(f"{run_dir}: not a folder")
    if not (run_dir / MANIFEST).exists() and not (run_dir / "truth.parquet").exists():
        raise ArtifactError(
            f"{run_dir}: not a run folder (no {MANIFEST}, no truth.parquet); "
            "make one with `capturekit run --run DIR`"
        )


def _table(path: Path, schema: str) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
    return read_table(path, schema) if path.exists() else None


def _csv_rows(path: Path) -> list[dict[str, str]] | None:
    if not path.exists():
        return None
    try:
        with path.open(newline="") as fh:
            return list(csv.DictReader(fh))
    except (OSError, csv.Error) as exc:
        raise ArtifactError(f"{path}: unreadable CSV ({exc})") from None


def load_run(run_dir: Path, scenario: Scenario | None = None, label: str | None = None) -> RunData:
    """Read a run folder's artifacts (the missing ones as None)."""
    _check_run_folder(run_dir)
    if scenario is None and (run_dir / "scenario.toml").exists():
        scenario = load_scenario(run_dir / "scenario.toml")
    truth = _table(run_dir / "truth.parquet", TRUTH_SCHEMA)
    frames = _table(run_dir / "frames.parquet", FRAMES_SCHEMA)
    meas = _table(run_dir / "measurements.parquet", MEASUREMENTS_SCHEMA)
    cl = _table(run_dir / CLOSED_LOOP_PARQUET, CLOSED_LOOP_SCHEMA)
    return RunData(
        run_dir,
        label or run_dir.name,
        read_manifest(run_dir),
        scenario,
        truth[0] if truth else None,
        frames[0] if frames else None,
        meas[0] if meas else None,
        meas[1] if meas else {},
        cl[0] if cl else None,
        read_events(run_dir / EVENTS_JSON) if (run_dir / EVENTS_JSON).exists() else None,
        _csv_rows(run_dir / "bench" / "vision.csv"),
        _csv_rows(run_dir / "bench" / "initial.csv"),
    )


# ---- writing a report folder -------------------------------------------------------------


class _Out:
    """The files of a report, written into its staging folder."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.files: list[str] = []

    def bytes(self, name: str, data: bytes) -> str:
        (self.folder / name).write_bytes(data)
        self.files.append(name)
        return name

    def figure(self, name: str, fig: Figure) -> str:
        return self.bytes(f"{name}.png", figs.png_bytes(fig))

    def table(self, section: Section, table: Table) -> None:
        section.table(table, self.bytes(f"{table.name}.csv", table.csv_text().encode()))

    def copy(self, src: Path, name: str) -> str:
        shutil.copyfile(src, self.folder / name)
        self.files.append(name)
        return name


def _write_folder(out_dir: Path, build: Any) -> list[str]:
    """Build the report in a staging folder that replaces ``out_dir`` whole when done."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir) as tmp:
        tmp.mkdir()
        out = _Out(tmp)
        page: Page = build(out)
        from capturekit.report.page import to_html, to_markdown

        out.bytes("index.html", to_html(page).encode())
        out.bytes("report.md", to_markdown(page).encode())
    return out.files


def _desired(scenario: Scenario | None) -> tuple[Sequence[float], Sequence[float]] | None:
    if scenario is None:
        return None
    a = scenario.approach
    return tuple(a.desired_position), tuple(a.desired_attitude_deg)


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


def _figure_pictures(out: _Out, run: RunData, section: Section) -> None:
    figures = run.run_dir / "figures"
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


# ---- rendering from outside --------------------------------------------------------------


def _scene_points(
    scenario: Scenario, states: Mapping[str, np.ndarray], samples: int = 40
) -> FloatArray:
    """Points every view must hold: body origins over the run and the panel's far corners."""
    n = len(states["time"])
    tgt = scenario.target
    Q = support_centre_triangle(tgt)
    root = max(Q[0, 1], Q[1, 1]) + 0.5 * tgt.support.bar_width + tgt.panel.gap
    tip = root + tgt.panel.length
    corners = np.array(
        [[0.0, tip, -0.5 * tgt.panel.height, 1.0], [0.0, tip, 0.5 * tgt.panel.height, 1.0]]
    )
    pts = []
    for row in np.unique(np.linspace(0, n - 1, samples).round().astype(int)):
        st = scene_state_from_columns(scenario, states, int(row))
        pts += [T[:3, 3] for T in st.bodies.values()]
        pts += list((st.bodies["target"] @ corners.T).T[:, :3])
    return np.asarray(pts)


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


def _nearest_row(times: np.ndarray, t: float) -> int:
    return int(np.argmin(np.abs(times - t)))


def _render_views(
    config: ReportConfig, run: RunData, snaps: list[Snapshot]
) -> tuple[list[np.ndarray], list[np.ndarray], list[float], np.ndarray | None]:
    """External snapshots, animation frames (with their times) and Fig. 7's clean left
    image of frame 0, rendered with the mission's renderer."""
    from capturekit.render.renderer import Renderer, RenderItem, create_context

    sc = run.scenario
    if sc is None:
        raise ArtifactError(f"{run.run_dir / 'scenario.toml'}: not found (needed to render)")
    states = run.states()
    times = np.asarray(states["time"], float)
    pts = _scene_points(sc, states)
    ctx = create_context()
    try:
        snap_cam = PinholeCamera(*config.snapshot_size_px, config.external_fov_deg)
        anim_cam = PinholeCamera(*config.animation_size_px, config.external_fov_deg)
        out: list[list[np.ndarray]] = []
        anim_times = list(np.arange(0.0, times[-1] + 1e-9, 1.0 / config.animation_hz))
        for cam, ts in ((snap_cam, [s.time_s for s in snaps]), (anim_cam, anim_times)):
            renderer = Renderer(sc, cam, ctx)
            T_view = external_viewpoint(
                pts, cam.fov_deg, cam.width_px, cam.height_px, padding_m=1.0
            )
            images = []
            for t in ts:
                st = scene_state_from_columns(sc, states, _nearest_row(times, float(t)))
                items = [RenderItem(name, T) for name, T in st.bodies.items()]
                images.append(quantize(renderer.render(T_view, items)))
            out.append(images)
        first = run.frames if run.frames is not None else run.truth
        clean = None
        if first is not None:
            clean = quantize(
                Renderer(sc, None, ctx).render_state(
                    scene_state_from_columns(sc, first, 0), "base_left"
                )
            )
    finally:
        ctx.release()
    return out[0], out[1], [float(t) for t in anim_times], clean


# ---- the single-run report ---------------------------------------------------------------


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
    rows.append(
        (
            "desired pose reached (s)",
            float(cl["reached_desired_pose_s"]),
            run.events.reached_desired_pose_s if run.events else None,
        )
    )
    ev = run.events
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


def _build_report(
    config: ReportConfig, run: RunData, published: Mapping[str, Any], out: _Out
) -> Page:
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
    cl_events = [run.events_dict]

    out.table(page.section("Summary"), _glance_table(run, published, init, tracking))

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
                out.figure("approach_truth", figs.approach(truth, _desired(sc))),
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

    s = page.section("The vision steps on one frame (Figs. 7–12)")
    snaps = (
        snapshot_times(run, published)
        if run.truth is not None or run.closed_loop is not None
        else []
    )
    rendered = _render_views(config, run, snaps) if snaps else None
    if rendered is not None and rendered[3] is not None:
        from capturekit.report.figures import new_figure

        fig = new_figure(5.0, 5.2)
        ax = fig.subplots()
        ax.imshow(rendered[3], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax.set_title("Emulated left image, frame 0, before noise")
        ax.set_xticks([])
        ax.set_yticks([])
        s.image(
            out.figure("fig07_left_image", fig),
            "Fig. 7: the emulated left image (512×512), rendered clean at frame 0.",
            48,
        )
    _figure_pictures(out, run, s)

    s = page.section("Snapshots from outside (Figs. 20–22)")
    if rendered is None:
        s.text("Nothing to render: no truth.parquet.")
    else:
        snap_imgs, anim, anim_t, _ = rendered
        from capturekit.io.images import encode_png

        for k, img in enumerate(snap_imgs):
            out.bytes(f"snapshot_{k + 1}.png", encode_png(img))
        s.image(
            out.figure("fig20_22_snapshots", figs.snapshots(snap_imgs, [x.title for x in snaps])),
            "Figs. 20–22: the scene from a fixed camera beside it (the mission's renderer): "
            + "; ".join(f"{k + 1}. {x.title}" for k, x in enumerate(snaps))
            + ". Each is also a PNG: snapshot_1.png … snapshot_3.png.",
        )
        from capturekit.report.animation import gif_bytes

        frame_ms = max(20, round(1000.0 / (config.animation_hz * config.animation_speedup)))
        gif = gif_bytes(anim, [f"t = {t:6.2f} s" for t in anim_t], frame_ms)
        s.image(
            out.bytes("mission.gif", gif),
            f"The mission, {config.animation_hz:g} frames per simulated second, played "
            f"{config.animation_speedup:g}× faster than real time.",
        )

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

    s = page.section("Manifest")
    s.text(
        f"manifest.json of the run: scenario {run.manifest.get('scenario', '—')}, seed "
        f"{run.manifest.get('seed', '—')}, scenario SHA-256 "
        f"`{run.manifest.get('scenario_sha256', '—')}`."
    )
    for t in manifest_tables(run.manifest):
        out.table(s, t)
    return page


def report(config: ReportConfig) -> ReportResult:
    """Write the run's report into ``run_dir/report`` (or ``out_dir``)."""
    t0 = time.perf_counter()
    run = load_run(config.run_dir, config.scenario)
    if run.truth is None and run.closed_loop is None:
        raise ArtifactError(
            f"{config.run_dir / 'truth.parquet'}: not found; "
            "run `capturekit run` (or `capturekit simulate`) first"
        )
    published = read_published()
    out_dir = config.out_dir or config.run_dir / REPORT_DIR
    files = _write_folder(out_dir, lambda out: _build_report(config, run, published, out))
    wall = time.perf_counter() - t0
    if out_dir.resolve().parent == config.run_dir.resolve() and run.scenario is not None:
        sc = run.scenario
        record_stage(
            config.run_dir,
            "report",
            scenario_name=sc.scenario.name,
            scenario_sha256=sc.digest(),
            seed=sc.seed,
            wall_time_s=wall,
            artifacts=[f"{out_dir.name}/{f}" for f in files],
            extra={"closed_loop": run.closed_loop is not None},
        )
    log.info("report: %d files in %.1f s -> %s", len(files), wall, out_dir / "index.html")
    return ReportResult(out_dir, tuple(files), run.closed_loop is not None, wall)


# ---- two runs side by side ---------------------------------------------------------------


def _labels(a: Path, b: Path) -> tuple[str, str]:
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


def _build_compare(runs: list[RunData], published: Mapping[str, Any], out: _Out) -> Page:
    a, b = runs
    page = Page(
        f"capturekit comparison: {a.label} against {b.label}",
        f"`{a.run_dir}` against `{b.run_dir}`. Regenerate with "
        f"`capturekit report --compare {a.run_dir} {b.run_dir}`.",
    )
    out.table(page.section("The runs"), _runs_table(runs))
    events = [r.events for r in runs]

    s = page.section("Events and the capture")
    if any(ev is not None for ev in events):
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

    s = page.section("Ground-truth approach")
    truths = [(r.label, r.truth) for r in runs if r.truth is not None]
    if truths:
        s.image(
            out.figure("approach_truth", figs.approach(truths, _desired(a.scenario))),
            "R1→R2 of both ground-truth runs (truth.parquet).",
        )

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
    return page


def compare(config: CompareConfig) -> ReportResult:
    """Two runs side by side, into ``out_dir`` (default: beside run A)."""
    t0 = time.perf_counter()
    la, lb = _labels(config.run_a, config.run_b)
    runs = [load_run(config.run_a, label=la), load_run(config.run_b, label=lb)]
    published = read_published()
    safe = [lab.replace("/", "_") for lab in (la, lb)]
    out_dir = config.out_dir or config.run_a.parent / f"compare-{safe[0]}-{safe[1]}"
    files = _write_folder(out_dir, lambda out: _build_compare(runs, published, out))
    wall = time.perf_counter() - t0
    log.info("compare: %d files in %.1f s -> %s", len(files), wall, out_dir / "index.html")
    return ReportResult(out_dir, tuple(files), all(r.closed_loop is not None for r in runs), wall)
