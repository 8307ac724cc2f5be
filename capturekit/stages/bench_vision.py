"""``capturekit bench vision``: every registered algorithm on the same images, side by side.

Two studies, both written as Markdown and CSV under ``RUN/bench/``:

- ``vision``: the run's recorded stereo pairs (``images.bag``): accuracy of R1→R2 and
  R1→Cap per axis (mean, RMS, 95th percentile), the SPEED score, the fraction of frames
  measured, and the speed (ms per stereo pair, pairs/s, and the ratio to the paper's method
  measured in the same run);
- ``initial``: the paper's initial state (Eqs. 32–37) rendered once and measured under
  ``seeds`` independent noise draws, beside the paper's numbers.
"""

from __future__ import annotations

import csv
import io
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.camera.measurement import SupportMeasurement
from capturekit.core.camera.noise import add_noise, frame_rng
from capturekit.core.config.scenario import Scenario
from capturekit.core.config.sensing import Acquisition
from capturekit.core.mission.metrics import AXES, ErrorSummary, pose_errors, speed_score
from capturekit.core.mission.scene import scene_state_from_columns
from capturekit.core.mission.truth import transform_from_columns
from capturekit.core.spatial.frames import FloatArray, pose_of_transform
from capturekit.io import catalog
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
from capturekit.io.calibration import read_calibration
from capturekit.io.manifest import machine
from capturekit.io.parquet import read_table
from capturekit.io.published import read_published
from capturekit.io.rosbag import read_stereo_frames
from capturekit.io.verify import guarded
from capturekit.stages._common import check_inputs, record_stage, staging

if TYPE_CHECKING:
    from capturekit.vision.interface import FrameInfo, VisionContext
    from capturekit.vision.sweep import BinScore

log = logging.getLogger(__name__)

BENCH_DIR = Path(catalog.BENCH_VISION_MD.path).parent.as_posix()
FRAMES_SCHEMA = catalog.FRAMES_PARQUET.schema_id
TARGETS = (("r2", "r1_r2", "R1→R2"), ("cap", "r1_cap", "R1→Cap"))


@dataclass(frozen=True)
class BenchVisionConfig:
    scenario: Scenario
    run_dir: Path
    algorithms: tuple[str, ...] = ()  # empty: every registered one
    initial_seeds: int = 0  # > 0: also the initial-state study with this many noise draws
    quiet: bool = False
    sweep_viewpoints: int = 0  # > 0: also the viewpoint sweep (bench/sweep.{md,csv})
    sweep_seed: int = 2010


@dataclass(frozen=True)
class AlgorithmScore:
    """One algorithm on one image set."""

    algorithm: str
    frames: int
    ok: int
    ms_per_pair: float  # mean, detections included
    errors: dict[str, ErrorSummary] = field(default_factory=dict)  # "r2", "cap"
    speed_score: float = float("nan")
    ms_median: float = float("nan")  # the typical (steady-state, tracking) frame

    @property
    def pairs_per_s(self) -> float:
        return 1000.0 / self.ms_per_pair if self.ms_per_pair > 0 else float("inf")


@dataclass(frozen=True)
class BenchVisionResult:
    machine: str
    recorded: list[AlgorithmScore]
    initial: list[AlgorithmScore]
    paths: list[Path]
    sweep: list[BinScore] = field(default_factory=list)


def _encoders(sc: Scenario, frames: dict[str, np.ndarray], row: int) -> FloatArray:
    """The arm's joint angles at a row of frames.parquet as its encoders read them (what
    the vision masks the arm's silhouette with)."""
    from capturekit.sim.sensors import encoder_angles

    return encoder_angles(
        sc.chaser.encoders, [frames[f"joint_angle_{j}"][row] for j in range(1, 7)]
    )


def _true_transforms(frames: dict[str, np.ndarray], prefix: str, rows: np.ndarray) -> FloatArray:
    out = np.empty((rows.size, 4, 4))
    for k, r in enumerate(rows):
        out[k] = transform_from_columns(frames, prefix, int(r))
    return out


def _score(
    name: str, results: list[SupportMeasurement], ms: list[float], truth: dict[str, FloatArray]
) -> AlgorithmScore:
    ok = np.array([m.ok for m in results], bool)
    errors: dict[str, ErrorSummary] = {}
    score = float("nan")
    if ok.any():
        for key, attr in (("r2", "T_r1_from_r2"), ("cap", "T_r1_from_cap")):
            T_meas = np.stack(
                [getattr(m, attr) for m, good in zip(results, ok, strict=True) if good]
            )
            errors[key] = ErrorSummary.of(pose_errors(T_meas, truth[key][ok]))
            if key == "r2":
                score = float(np.mean(speed_score(T_meas, truth[key][ok])))
    else:
        errors = {k: ErrorSummary.of(np.zeros((0, 6))) for k in ("r2", "cap")}
    return AlgorithmScore(
        name, len(results), int(ok.sum()), float(np.mean(ms)), errors, score, float(np.median(ms))
    )


def _run(
    factory_name: str,
    ctx: VisionContext,
    pairs: list[tuple[np.ndarray, np.ndarray]],
    infos: list[FrameInfo],
    fresh_each: bool,
) -> tuple[list[SupportMeasurement], list[float]]:
    import cv2

    from capturekit.vision.algorithms import get_algorithm

    factory = get_algorithm(factory_name)
    alg = factory(ctx)
    results, ms = [], []
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # speed is quoted for one core
    try:
        for (left, right), info in zip(pairs, infos, strict=True):
            if fresh_each:
                alg = factory(ctx)
            t0 = time.perf_counter()
            results.append(alg.measure(left, right, info))
            ms.append((time.perf_counter() - t0) * 1e3)
    finally:
        cv2.setNumThreads(threads)
    return results, ms


def bench_vision(config: BenchVisionConfig) -> BenchVisionResult:
    """Run the studies and write ``bench/vision.{md,csv}`` (and ``initial.{md,csv}``)."""
    from capturekit.vision.algorithms import available, get_algorithm
    from capturekit.vision.context import frame_info, undistorter, vision_context

    sc, run_dir = config.scenario, ensure_run_folder(config.run_dir)
    # before any work: the outputs' folder is writable and the inputs are what was recorded
    ensure_run_folder(run_dir / BENCH_DIR)
    check_inputs(
        run_dir,
        "bench vision",
        (catalog.IMAGES_BAG.path, catalog.FRAMES_PARQUET.path, catalog.CALIBRATION_JSON.path),
    )
    t_start = time.perf_counter()

    names = config.algorithms or tuple(available())
    for name in names:
        get_algorithm(name)  # an unknown name is one clear error, before any work
    if "paper" not in names:
        names = ("paper", *names)  # the speed baseline
    frames, _ = read_table(catalog.FRAMES_PARQUET.under(run_dir), FRAMES_SCHEMA)
    calibration = read_calibration(catalog.CALIBRATION_JSON.under(run_dir))
    ctx = vision_context(sc, calibration, scene_state_from_columns(sc, frames, 0))
    # Decode (and undistort, as measure does) first, so that only the algorithms are timed.
    undistort = undistorter(sc, calibration)
    pairs = [
        undistort.pair(f.left, f.right)
        for f in guarded(
            read_stereo_frames(catalog.IMAGES_BAG.under(run_dir)),
            catalog.IMAGES_BAG.under(run_dir),
            "images bag",
        )
    ]
    rows = np.arange(len(pairs))
    truth = {key: _true_transforms(frames, prefix, rows) for key, prefix, _ in TARGETS}
    infos = [
        frame_info(sc, scene_state_from_columns(sc, frames, k), _encoders(sc, frames, k))
        for k in range(len(pairs))
    ]
    recorded = []
    for name in names:
        results, ms = _run(name, ctx, pairs, infos, fresh_each=False)
        recorded.append(_score(name, results, ms, truth))
        log.info(
            "%s: %d/%d ok, %.2f ms per pair",
            name,
            recorded[-1].ok,
            len(pairs),
            recorded[-1].ms_per_pair,
        )
    initial: list[AlgorithmScore] = []
    if config.initial_seeds > 0:
        initial = _initial_study(sc, calibration, frames, names, config.initial_seeds)
    sweep: list[BinScore] = []
    if config.sweep_viewpoints > 0:
        sweep = _sweep_study(
            sc, calibration, frames, names, config.sweep_viewpoints, config.sweep_seed
        )
    paths = _commit(config, names, (recorded, initial, sweep), (frames, len(pairs)), t_start)
    return BenchVisionResult(machine(), recorded, initial, paths, sweep)


def _commit(
    config: BenchVisionConfig,
    names: tuple[str, ...],
    studies: tuple[list[AlgorithmScore], list[AlgorithmScore], list[BinScore]],
    frames_and_pairs: tuple[dict[str, np.ndarray], int],
    t_start: float,
) -> list[Path]:
    """The studies' tables staged and committed with the stage's manifest entry in one
    step (``io.atomic``); the paths they have in the run folder."""
    sc, run_dir = config.scenario, config.run_dir
    (recorded, initial, sweep), (frames, n_pairs) = studies, frames_and_pairs
    with staging(run_dir, "bench_vision") as staged:
        out_dir = staged.path(BENCH_DIR)
        out_dir.mkdir()
        files = _write(out_dir, "vision", _recorded_markdown(recorded, n_pairs), recorded)
        if config.initial_seeds > 0:
            files += _write(out_dir, "initial", _initial_markdown(sc, initial, frames), initial)
        if config.sweep_viewpoints > 0:
            files += _write_sweep(
                out_dir, sweep, config.sweep_viewpoints, config.sweep_seed, sc.vision.acquisition
            )
        artifacts = [f.relative_to(staged.out).as_posix() for f in files]
        record_stage(
            run_dir,
            "bench_vision",
            sc,
            wall_time_s=time.perf_counter() - t_start,
            artifacts=artifacts,
            extra={
                "algorithms": list(names),
                "initial_seeds": config.initial_seeds,
                "sweep_viewpoints": config.sweep_viewpoints,
                "sweep_seed": config.sweep_seed,
            },
            staged=staged,
        )
    return [run_dir / a for a in artifacts]


def _initial_study(
    sc: Scenario,
    calibration: StereoCalibration,
    frames: dict[str, np.ndarray],
    names: tuple[str, ...],
    seeds: int,
) -> list[AlgorithmScore]:
    """Frame 0 rendered once, measured under independent noise draws (no tracking)."""
    from capturekit.render.renderer import Renderer
    from capturekit.vision.context import frame_info, undistorter, vision_context

    state = scene_state_from_columns(sc, frames, 0)
    renderer = Renderer(sc)
    clean = [renderer.render_state(state, cam) for cam in ("base_left", "base_right")]
    renderer.release()
    undistort = undistorter(sc, calibration)
    pairs = []
    for seed in range(seeds):
        # Streams apart from those of the recorded frames (seed, frame, camera).
        left, right = (
            add_noise(img, sc.noise, frame_rng(sc.seed + 1_000_003 * (seed + 1), 0, c))
            for c, img in enumerate(clean)
        )
        pairs.append(undistort.pair(left, right))
    ctx = vision_context(sc, calibration, state)
    rows = np.zeros(seeds, int)
    truth = {key: _true_transforms(frames, prefix, rows) for key, prefix, _ in TARGETS}
    scores = []
    infos = [frame_info(sc, state, _encoders(sc, frames, 0))] * seeds
    for name in names:
        results, ms = _run(name, ctx, pairs, infos, fresh_each=True)
        scores.append(_score(name, results, ms, truth))
    return scores


def _sweep_study(
    sc: Scenario,
    calibration: StereoCalibration,
    frames: dict[str, np.ndarray],
    names: tuple[str, ...],
    count: int,
    seed: int,
) -> list[BinScore]:
    """Seeded random viewpoints about frame 0's chaser, each rendered once with its own Sun
    and noise, and measured by every algorithm from scratch (its acquisition included)."""
    from capturekit.render.renderer import Renderer
    from capturekit.vision.algorithms import get_algorithm
    from capturekit.vision.context import frame_info, undistorter, vision_context
    from capturekit.vision.sweep import (
        SweepConfig,
        sample_viewpoints,
        score_bins,
        viewpoint_scenario,
        viewpoint_scene,
    )

    first = scene_state_from_columns(sc, frames, 0)
    arm = _encoders(sc, frames, 0)  # every viewpoint is about frame 0's chaser
    viewpoints = sample_viewpoints(sc, first, SweepConfig(count=count, seed=seed))
    renderer = Renderer(sc)
    undistort = undistorter(sc, calibration)
    factories = {name: get_algorithm(name) for name in names}
    results: dict[str, list[SupportMeasurement]] = {name: [] for name in names}
    t0 = time.perf_counter()
    try:
        for vp in viewpoints:
            sc_vp = viewpoint_scenario(sc, vp)
            state = viewpoint_scene(first, vp)
            # The Sun is a uniform of the one renderer: no new context per viewpoint.
            renderer.set_sun_direction(vp.sun_direction_o2)
            left, right = (
                add_noise(
                    renderer.render_state(state, cam),
                    sc_vp.noise,
                    frame_rng(seed + 2_000_003, vp.index, c),
                )
                for c, cam in enumerate(("base_left", "base_right"))
            )
            left, right = undistort.pair(left, right)
            # The operator's click on this viewpoint's truth, and its lighting.
            ctx = vision_context(sc_vp, calibration, state)
            info = frame_info(sc_vp, state, arm)
            for name, factory in factories.items():
                results[name].append(factory(ctx).measure(left, right, info))
    finally:
        renderer.release()
    log.info("sweep: %d viewpoints in %.1f s", len(viewpoints), time.perf_counter() - t0)
    return [b for name in names for b in score_bins(name, viewpoints, results[name], sc.navigation)]


def _sweep_markdown(bins: list[BinScore], count: int, seed: int, acquisition: str) -> str:
    lines = [
        f"# Viewpoint sweep: {count} seeded viewpoints (seed {seed})",
        "",
        f"Machine: {machine()}. R1→R2 at a range of 1.6–8 m from Σ_R1, anywhere in the field",
        "of view, the target turned ±20° per axis, the Sun lighting the support, image noise",
        "σ × 1–2; each viewpoint measured from scratch, with the scenario's acquisition",
        f"(vision.acquisition = {acquisition!r}; 'operator': the reference points from its",
        "truth). Rates and errors over the viewpoints whose P1–P6 are all in both images;",
        "wrong: ok but more than 2 cm or 2° off (out of view: the ok and the wrong ok poses",
        "among the others, the support partly out of an image). Depth along the line of",
        "sight, lateral across it (RMS, mm); attitude RMS",
        "per axis of Σ_R2 (°); 99th percentiles of |e_p| (mm) and of the rotation angle (°);",
        "NEES of the 6-dof pose error (expected 6) with the measurement's covariance.",
        "Issue 13's yardsticks, each viewpoint's error by its own range R: depth / R² (mm/m²)",
        "and attitude per axis / R (°/m), RMS (goals ≤ 0.1), and p99 / RMS of |e_p| and of",
        "the angle (goal ≤ 3).",
        "",
        "| algorithm | range (m) | in view | recognised | wrong | ok / wrong (out of view) "
        "| depth RMS | lateral RMS | attitude RMS (°) | p99 pos | p99 att | NEES "
        "| depth / R² | attitude / R | p99 / RMS pos, att |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---|---|",
    ]
    for b in bins:
        att = " / ".join(_fmt(v, 2) for v in b.attitude_rms_deg)
        att_r = " / ".join(_fmt(v, 3) for v in b.attitude_rms_per_r)
        lines.append(
            f"| {b.algorithm} | {b.range_lo_m:.1f}–{b.range_hi_m:.1f} | "
            f"{b.in_view}/{b.viewpoints} | {b.ok} ({_pct(b.recognition)}) | "
            f"{b.wrong} ({_pct(b.wrong_rate)}) | {b.ok_out_of_view} / {b.wrong_out_of_view} | "
            f"{_fmt(b.depth_rms_mm, 1)} | {_fmt(b.lateral_rms_mm, 1)} | {att} | "
            f"{_fmt(b.position_p99_mm, 1)} | {_fmt(b.attitude_p99_deg, 2)} | "
            f"{_fmt(b.nees_mean, 1)} | {_fmt(b.depth_rms_per_r2, 3)} | {att_r} | "
            f"{_fmt(b.position_p99_over_rms, 1)}, {_fmt(b.attitude_p99_over_rms, 1)} |"
        )
    return "\n".join(lines) + "\n"


def _pct(x: float) -> str:
    return "—" if not np.isfinite(x) else f"{100 * x:.1f} %"


def _write_sweep(
    out_dir: Path, bins: list[BinScore], count: int, seed: int, acquisition: Acquisition
) -> list[Path]:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(
        [
            "algorithm", "range_lo_m", "range_hi_m", "viewpoints", "in_view", "ok", "wrong",
            "wrong_out_of_view", "recognition", "wrong_rate", "depth_rms_mm", "lateral_rms_mm",
            "att1_rms_deg", "att2_rms_deg", "att3_rms_deg", "position_rms_mm",
            "attitude_rms_deg", "position_p99_mm", "attitude_p99_deg", "nees_mean",
            "depth_rms_per_r2", "att1_rms_per_r", "att2_rms_per_r", "att3_rms_per_r",
            "position_p99_over_rms", "attitude_p99_over_rms", "ok_out_of_view",
        ]
    )  # fmt: skip
    for b in bins:
        w.writerow(
            [
                b.algorithm, b.range_lo_m, b.range_hi_m, b.viewpoints, b.in_view, b.ok, b.wrong,
                b.wrong_out_of_view, b.recognition, b.wrong_rate, b.depth_rms_mm,
                b.lateral_rms_mm, *b.attitude_rms_deg, b.position_rms_mm,
                b.attitude_angle_rms_deg, b.position_p99_mm, b.attitude_p99_deg, b.nees_mean,
                b.depth_rms_per_r2, *b.attitude_rms_per_r, b.position_p99_over_rms,
                b.attitude_p99_over_rms, b.ok_out_of_view,
            ]
        )  # fmt: skip
    md = out_dir / catalog.BENCH_SWEEP_MD.path.rsplit("/", 1)[-1]
    cs = out_dir / catalog.BENCH_SWEEP_CSV.path.rsplit("/", 1)[-1]
    atomic_write_bytes(md, _sweep_markdown(bins, count, seed, acquisition.value).encode())
    atomic_write_bytes(cs, buf.getvalue().encode())
    return [md, cs]


def _fmt(v: float, digits: int = 4) -> str:
    return "—" if not np.isfinite(v) else f"{v:.{digits}f}"


def _recorded_markdown(scores: list[AlgorithmScore], n: int) -> str:
    base = next(s for s in scores if s.algorithm == "paper")
    lines = [
        f"# Vision benchmark: {n} recorded stereo pairs",
        "",
        f"Machine: {machine()}. Errors are measured − true, for frames measured `ok`; positions",
        "in mm, attitudes as the paper's Z-Y-X Euler angles in degrees. Speed: one core,",
        "ms per stereo pair: the mean includes the (re)detections, the median is the typical",
        "frame (tracking, for trackers); speed-ups are against the paper's method in the same",
        "run.",
        "",
        "| algorithm | ok | ms/pair | pairs/s | speed-up | median ms/pair | median pairs/s "
        "| median speed-up | SPEED score |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in scores:
        lines.append(
            f"| {s.algorithm} | {s.ok}/{s.frames} | {s.ms_per_pair:.2f} | "
            f"{s.pairs_per_s:.0f} | {base.ms_per_pair / s.ms_per_pair:.1f}× | "
            f"{s.ms_median:.2f} | {1000.0 / s.ms_median:.0f} | "
            f"{base.ms_median / s.ms_median:.1f}× | {_fmt(s.speed_score)} |"
        )
    for key, _, label in TARGETS:
        lines += [
            "",
            f"## {label} errors (RMS; mean; 95th percentile of |e|)",
            "",
            "| algorithm | " + " | ".join(_axis_label(a) for a in AXES) + " |",
            "|---|" + "---:|" * len(AXES),
        ]
        for s in scores:
            e = s.errors[key]
            cells = [
                f"{_fmt(_scale(a) * e.rms[i], 2)}; {_fmt(_scale(a) * e.mean[i], 2)}; "
                f"{_fmt(_scale(a) * e.p95[i], 2)}"
                for i, a in enumerate(AXES)
            ]
            lines.append(f"| {s.algorithm} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _axis_label(axis: str) -> str:
    return (
        f"{axis} (mm)"
        if axis in "xyz"
        else {"psi1": "ψ1 (°)", "psi2": "ψ2 (°)", "psi3": "ψ3 (°)"}[axis]
    )


def _scale(axis: str) -> float:
    return 1000.0 if axis in "xyz" else 1.0


def _initial_markdown(
    sc: Scenario, scores: list[AlgorithmScore], frames: dict[str, np.ndarray]
) -> str:
    pub = read_published()
    truth = {
        key: pose_of_transform(_true_transforms(frames, prefix, np.zeros(1, int))[0])
        for key, prefix, _ in TARGETS
    }
    n = scores[0].frames if scores else 0
    lines = [
        f"# The paper's initial state (Eqs. 32–37): {n} noise draws",
        "",
        f"Machine: {machine()}. Truth from the simulation at t = 0; errors measured − true",
        "(the paper prints true − measured: its signs are flipped here to compare). Positions in",
        "m, attitudes in degrees; per algorithm: mean, RMS and 95th percentile of |e| over the",
        "draws, with the calibrated C_L, C_R. The paper's figures are one measurement.",
    ]
    for key, prefix, label in TARGETS:
        p_true, psi_true = truth[key]
        paper_err = -np.r_[
            pub["initial_error"][f"{prefix}_position"],
            pub["initial_error"][f"{prefix}_attitude_deg"],
        ]
        paper_truth = np.r_[
            pub["initial_truth"][f"{prefix}_position"],
            pub["initial_truth"][f"{prefix}_attitude_deg"],
        ]
        lines += [
            "",
            f"## {label}",
            "",
            "| | " + " | ".join(("x", "y", "z", "ψ1", "ψ2", "ψ3")) + " |",
            "|---|" + "---:|" * 6,
            "| truth (ours) | " + " | ".join(_fmt(v) for v in np.r_[p_true, psi_true]) + " |",
            "| truth (paper, Eqs. 32–33) | " + " | ".join(_fmt(v) for v in paper_truth) + " |",
            "| error (paper, Eqs. 36–37) | " + " | ".join(_fmt(v) for v in paper_err) + " |",
        ]
        for s in scores:
            e = s.errors[key]
            for stat in ("mean", "rms", "p95"):
                vals = getattr(e, stat)
                lines.append(
                    f"| {s.algorithm} {stat} ({s.ok}/{s.frames} ok) | "
                    + " | ".join(_fmt(v) for v in vals)
                    + " |"
                )
    return "\n".join(lines) + "\n"


def _write(out_dir: Path, stem: str, markdown: str, scores: list[AlgorithmScore]) -> list[Path]:
    buf = io.StringIO()
    w = csv.writer(buf)
    header = ["algorithm", "frames", "ok", "ms_per_pair", "pairs_per_s", "ms_median", "speed_score"]
    for key in ("r2", "cap"):
        for stat in ("mean", "rms", "p95"):
            header += [f"{key}_{axis}_{stat}" for axis in AXES]
    w.writerow(header)
    for s in scores:
        row: list[object] = [
            s.algorithm,
            s.frames,
            s.ok,
            round(s.ms_per_pair, 4),
            round(s.pairs_per_s, 2),
            round(s.ms_median, 4),
            s.speed_score,
        ]
        for key in ("r2", "cap"):
            for stat in ("mean", "rms", "p95"):
                row += list(getattr(s.errors[key], stat))
        w.writerow(row)
    md, cs = out_dir / f"{stem}.md", out_dir / f"{stem}.csv"
    atomic_write_bytes(md, markdown.encode())
    atomic_write_bytes(cs, buf.getvalue().encode())
    return [md, cs]
