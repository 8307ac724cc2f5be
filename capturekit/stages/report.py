"""Stage ``report``: a run's results beside the paper's, and two runs side by side.

``report(ReportConfig(run_dir))`` reads what the run folder holds and writes
``run_dir/report/``: ``index.html`` (self-contained: images are PNG and GIF files beside
it, no script, nothing from the network), ``report.md`` (the same content), the figures as
PNG and the tables as CSV. What a stage did not produce is said in the report (the closed
loop not run, no vision benchmark …) instead of failing; only ``truth.parquet`` (or, for an
imported recording, ``frames.parquet``) is needed.

``compare(CompareConfig(run_a, run_b))`` writes the same kind of folder for two runs:
events (CP&C against separated when the runs differ by their planner), tracking and
measurement error tables, overlaid figures.

Snapshots (Figs. 20–22) and the mission's animation are rendered here, with the mission's
own renderer from a fixed external viewpoint (``core.camera.viewpoint``) beside the scene,
and handed to the report package (``capturekit.report.build``, ``.compare``), which reads
the run (``.run_data``), draws the figures, makes the tables and writes the folder.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capturekit.core.camera.noise import quantize
from capturekit.core.camera.pinhole import PinholeCamera
from capturekit.core.camera.viewpoint import external_viewpoint
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import scene_state_from_columns
from capturekit.core.spatial.frames import FloatArray
from capturekit.core.spatial.geometry import panel_root_y
from capturekit.errors import ArtifactError
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.published import read_published
from capturekit.report.build import ExternalViews, Snapshot, build_report, snapshot_times
from capturekit.report.compare import build_compare, run_labels
from capturekit.report.folder import ReportFiles, write_report_folder
from capturekit.report.page import Page
from capturekit.report.run_data import INPUTS, RunData, check_run_folder, load_run
from capturekit.stages._common import check_inputs, record_stage, staging

log = logging.getLogger(__name__)

REPORT_DIR = catalog.REPORT_DIR.path


@dataclass(frozen=True)
class ReportConfig:
    """Inputs of ``report``."""

    run_dir: Path
    scenario: Scenario | None = None  # default: the run's scenario.toml
    out_dir: Path | None = None  # default: the run folder's report folder (REPORT_DIR)
    animation_hz: float = 2.0  # rendered frames per simulated second
    animation_speedup: float = 10.0  # the GIF plays this many times faster than real time
    # At most this many animation frames: a longer mission is drawn at a lower rate and
    # played faster in proportion (the GIF's length and the report's memory stay bounded).
    animation_max_frames: int = 400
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


# ---- rendering from outside --------------------------------------------------------------


def _scene_points(
    scenario: Scenario, states: Mapping[str, np.ndarray], samples: int = 40
) -> FloatArray:
    """Points every view must hold: body origins over the run and the panel's far corners."""
    n = len(states["time"])
    tgt = scenario.target
    root = panel_root_y(tgt)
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


def _nearest_row(times: np.ndarray, t: float) -> int:
    return int(np.argmin(np.abs(times - t)))


def _render_views(config: ReportConfig, run: RunData, snaps: list[Snapshot]) -> ExternalViews:
    """External snapshots, animation frames (with their times) and Fig. 7's clean left
    image of frame 0, rendered with the mission's renderer."""
    from capturekit.io.images import encode_png
    from capturekit.render.renderer import Renderer, RenderItem, create_context

    sc = run.scenario
    if sc is None:
        raise ArtifactError(
            f"{catalog.SCENARIO_TOML.under(run.run_dir)}: not found (needed to render)"
        )
    states = run.states()
    times = np.asarray(states["time"], float)
    pts = _scene_points(sc, states)
    ctx = create_context()
    try:
        snap_cam = PinholeCamera(*config.snapshot_size_px, config.external_fov_deg)
        anim_cam = PinholeCamera(*config.animation_size_px, config.external_fov_deg)
        out: list[list[np.ndarray]] = []
        anim_hz = _animation_hz(config, float(times[-1]))
        anim_times = list(np.arange(0.0, times[-1] + 1e-9, 1.0 / anim_hz))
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
    return ExternalViews(
        tuple(snaps),
        tuple(out[0]),
        tuple(encode_png(img) for img in out[0]),
        tuple(out[1]),
        tuple(float(t) for t in anim_times),
        clean,
        anim_hz,
        config.animation_speedup * config.animation_hz / anim_hz,
    )


def _animation_hz(config: ReportConfig, end_s: float) -> float:
    """The animation's frames per simulated second: ``animation_hz``, or lower where the
    mission would need more than ``animation_max_frames`` frames."""
    if end_s * config.animation_hz + 1 <= config.animation_max_frames:
        return config.animation_hz
    return (config.animation_max_frames - 1) / end_s


# ---- the stage --------------------------------------------------------------------------


def report(config: ReportConfig) -> ReportResult:
    """Write the run's report into ``run_dir/report`` (or ``out_dir``).

    Before any work the run folder is checked (writable and recovered when the report goes
    into it) and each input the run holds verified against the manifest
    (``io.verify``); the report is built in the stage's staging folder and committed with
    its manifest entry in one step (``io.atomic``)."""
    t0 = time.perf_counter()
    run_dir = config.run_dir
    check_run_folder(run_dir)
    out_dir = config.out_dir or run_dir / REPORT_DIR
    in_run = out_dir.resolve() == (run_dir / REPORT_DIR).resolve()
    if in_run:
        ensure_run_folder(run_dir)
    check_inputs(run_dir, "report", [a.path for a in INPUTS if a.under(run_dir).exists()])
    run = load_run(run_dir, config.scenario)
    if run.truth is None and run.closed_loop is None and run.frames is None:
        raise ArtifactError(
            f"{catalog.TRUTH_PARQUET.under(run_dir)}: not found; "
            "run `capturekit run` (or `capturekit simulate`) first"
        )
    published = read_published()
    # The truth, the closed loop or the frames are there (checked above): a scene to render.
    views = _render_views(config, run, snapshot_times(run, published))

    def build(out: ReportFiles) -> Page:
        return build_report(run, published, views, out)

    if not in_run or run.scenario is None:
        files = write_report_folder(out_dir, build)
    else:
        with staging(run_dir, "report") as staged:
            files = write_report_folder(staged.path(REPORT_DIR), build)
            record_stage(
                run_dir,
                "report",
                run.scenario,
                wall_time_s=time.perf_counter() - t0,
                artifacts=[REPORT_DIR],
                extra={"closed_loop": run.closed_loop is not None},
                staged=staged,
            )
    wall = time.perf_counter() - t0
    log.info("report: %d files in %.1f s -> %s", len(files), wall, out_dir / "index.html")
    return ReportResult(out_dir, tuple(files), run.closed_loop is not None, wall)


def compare(config: CompareConfig) -> ReportResult:
    """Two runs side by side, into ``out_dir`` (default: beside run A)."""
    t0 = time.perf_counter()
    la, lb = run_labels(config.run_a, config.run_b)
    runs = [load_run(config.run_a, label=la), load_run(config.run_b, label=lb)]
    published = read_published()
    safe = [lab.replace("/", "_") for lab in (la, lb)]
    out_dir = config.out_dir or config.run_a.parent / f"compare-{safe[0]}-{safe[1]}"
    files = write_report_folder(out_dir, lambda out: build_compare(runs, published, out))
    wall = time.perf_counter() - t0
    log.info("compare: %d files in %.1f s -> %s", len(files), wall, out_dir / "index.html")
    return ReportResult(out_dir, tuple(files), all(r.closed_loop is not None for r in runs), wall)
