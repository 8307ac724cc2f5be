"""Stage ``measure``: offline pose extraction on a recorded images bag.

Reads ``images.bag``, ``frames.parquet`` and ``calibration.json``; writes
``measurements.parquet`` and ``vision.bag`` (the measured and the true R1→R2 and R1→Cap
poses at the image stamps, for evo and Foxglove).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.camera.measurement import SupportMeasurement
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import scene_state_from_columns
from capturekit.core.mission.truth import ColumnSpec
from capturekit.core.spatial.frames import FloatArray, quat_wxyz_from_rotation
from capturekit.errors import ArtifactError, ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.calibration import read_calibration
from capturekit.io.parquet import check_finite, read_table, write_table
from capturekit.io.ros_messages import POSE_STAMPED, pose_stamped
from capturekit.io.rosbag import open_bag, read_stereo_frames
from capturekit.io.verify import guarded
from capturekit.stages._common import Staging, check_inputs, progress, record_stage, staging

log = logging.getLogger(__name__)

MEASUREMENTS_PARQUET = catalog.MEASUREMENTS_PARQUET.path
MEASUREMENTS_SCHEMA = catalog.MEASUREMENTS_PARQUET.schema_id
VISION_BAG = catalog.VISION_BAG.path
FRAMES_SCHEMA = catalog.FRAMES_PARQUET.schema_id
STEPS = ("median", "canny", "hough", "recognise", "refine", "triangulate", "frames")
_CORNERS = tuple(f"p{k}" for k in range(1, 7))


@dataclass(frozen=True)
class MeasureConfig:
    """Inputs of ``measure``."""

    scenario: Scenario
    run_dir: Path
    algorithm: str = "subpixel"
    quiet: bool = False


@dataclass(frozen=True)
class MeasureResult:
    run_dir: Path
    algorithm: str
    frames: int
    ok: int
    wall_time_s: float
    ms_per_frame: float


def measurement_columns() -> list[ColumnSpec]:
    """Schema of measurements.parquet."""
    specs = [
        ColumnSpec("frame", "1", "frame index in images.bag", "int64"),
        ColumnSpec("stamp_ns", "ns", "image time", "int64"),
        ColumnSpec("available_ns", "ns", "image time + processing latency", "int64"),
        ColumnSpec("time", "s", "image time"),
        ColumnSpec("available_time", "s", "when the result is available to the GNC"),
        ColumnSpec("status", "", "ok, not_recognised, out_of_view or degenerate", "str"),
    ]
    for frame, desc in (("r1_r2", "Σ_R2 in Σ_R1, measured"), ("r1_cap", "Σ_Cap in Σ_R1, measured")):
        specs += [ColumnSpec(f"{frame}_position_{c}", "m", desc) for c in "xyz"]
        specs += [ColumnSpec(f"{frame}_quat_{c}", "1", desc) for c in "wxyz"]
    for side in ("left", "right"):
        for p in _CORNERS:
            specs += [
                ColumnSpec(f"{side}_{p}_{c}", "px", f"{p.upper()} in the {side} image")
                for c in "uv"
            ]
    for p in _CORNERS:
        specs += [ColumnSpec(f"{p}_{c}", "m", f"triangulated {p.upper()} in Σ_R1") for c in "xyz"]
    specs += [ColumnSpec(f"ms_{step}", "ms", f"time spent in step {step}") for step in STEPS]
    specs.append(ColumnSpec("ms_total", "ms", "time for the stereo pair"))
    return specs


def _pose_columns(T: FloatArray) -> list[float]:
    if not np.all(np.isfinite(T)):
        return [np.nan] * 7
    q = quat_wxyz_from_rotation(Rotation.from_matrix(T[:3, :3]))
    return [*T[:3, 3].tolist(), *q.tolist()]


def measure(config: MeasureConfig) -> MeasureResult:
    """Run one algorithm over the recorded stereo pairs of a run."""
    from capturekit.vision.algorithms import get_algorithm
    from capturekit.vision.context import undistorter, vision_context

    sc, run_dir = config.scenario, config.run_dir
    images_bag = catalog.IMAGES_BAG.under(run_dir)
    check_inputs(
        run_dir,
        "measure",
        (catalog.IMAGES_BAG.path, catalog.FRAMES_PARQUET.path, catalog.CALIBRATION_JSON.path),
    )
    factory = get_algorithm(config.algorithm)
    frames_path = catalog.FRAMES_PARQUET.under(run_dir)
    frames, frames_meta = read_table(frames_path, FRAMES_SCHEMA)
    # A recording imported without a ground-truth topic has NaN truth columns by design;
    # anywhere else a non-finite value is a damaged table.
    no_truth = frames_meta.get("recording") is not None and frames_meta.get("truth") is None
    checked = (
        ["frame", "stamp_ns", "time"]
        if no_truth
        else [c for c in frames if not c.startswith("ms_")]
    )
    check_finite(frames_path, frames, checked)
    if frames["frame"].size == 0:
        raise ArtifactError(f"{frames_path}: no frames")
    calibration = read_calibration(catalog.CALIBRATION_JSON.under(run_dir))
    # Only once the inputs are there: a mistyped --run is not created on the way to failing.
    ensure_run_folder(run_dir)
    undistort = undistorter(sc, calibration)
    try:
        algorithm = factory(
            vision_context(sc, calibration, scene_state_from_columns(sc, frames, 0))
        )
    except TypeError as exc:
        raise ScenarioError(f"--algorithm {config.algorithm}: not an algorithm ({exc})") from None
    if not callable(getattr(algorithm, "measure", None)):
        raise ScenarioError(f"--algorithm {config.algorithm}: not an algorithm (no measure())")
    with staging(run_dir, "measure") as staged:
        return _measure(config, algorithm, undistort, frames, images_bag, staged)


def _measure(
    config: MeasureConfig,
    algorithm: Any,
    undistort: Any,
    frames: dict[str, np.ndarray],
    images_bag: Path,
    staged: Staging,
) -> MeasureResult:
    """The work of ``measure`` once its inputs are checked; outputs go to ``staged``."""
    sc, run_dir = config.scenario, config.run_dir
    n = int(frames["frame"].size)
    t0 = time.perf_counter()
    rows, results = _measure_frames(config, algorithm, undistort, frames, images_bag)
    wall = time.perf_counter() - t0
    if len(rows) != n:
        raise ArtifactError(f"{images_bag}: {len(rows)} stereo pairs, frames.parquet lists {n}")
    specs = measurement_columns()
    columns = {
        s.name: np.array([r[i] for r in rows], dtype=object if s.dtype == "str" else None)
        for i, s in enumerate(specs)
    }
    meta = {
        "scenario": sc.scenario.name,
        "scenario_sha256": sc.digest(),
        "seed": sc.seed,
        "algorithm": config.algorithm,
        "latency_s": sc.vision.latency_s,
        "epoch_utc": sc.simulation.epoch_utc,
    }
    write_table(staged.path(MEASUREMENTS_PARQUET), columns, specs, MEASUREMENTS_SCHEMA, meta)
    _write_vision_bag(staged.path(VISION_BAG), frames, results, sc.simulation.epoch_ns)
    ok = sum(1 for _, m in results if m.ok)
    ms = float(np.mean(columns["ms_total"])) if rows else 0.0
    record_stage(
        run_dir,
        "measure",
        sc,
        wall_time_s=wall,
        artifacts=[MEASUREMENTS_PARQUET, VISION_BAG],
        extra={"algorithm": config.algorithm, "frames": n, "ok": ok, "ms_per_frame": round(ms, 3)},
        staged=staged,
    )
    log.info(
        "measured %d stereo pairs with %s: %d ok, %.2f ms per pair", n, config.algorithm, ok, ms
    )
    return MeasureResult(run_dir, config.algorithm, n, ok, wall, ms)


def _measure_frames(
    config: MeasureConfig,
    algorithm: Any,
    undistort: Any,
    frames: dict[str, np.ndarray],
    images_bag: Path,
) -> tuple[list[list[object]], list[tuple[int, SupportMeasurement]]]:
    """The algorithm over every stereo pair of the images bag: the table's rows and the
    measurements by frame."""
    from capturekit.sim.sensors import encoder_angles
    from capturekit.vision.context import frame_info

    sc = config.scenario
    n = int(frames["frame"].size)
    latency_ns = round(sc.vision.latency_s * 1e9)
    rows: list[list[object]] = []
    results: list[tuple[int, SupportMeasurement]] = []
    with progress(n, f"measure {config.algorithm}", "pair", config.quiet) as bar:
        for frame in guarded(read_stereo_frames(images_bag), images_bag, "images bag"):
            if frame.index >= n or int(frames["stamp_ns"][frame.index]) != frame.stamp_ns:
                raise ArtifactError(
                    f"{images_bag}: frame {frame.index} "
                    f"(stamp {frame.stamp_ns} ns) "
                    "does not match frames.parquet"
                )
            left, right = undistort.pair(frame.left, frame.right)
            # The scene the chaser knows, and its arm as the encoders read it at the image.
            joints = [frames[f"joint_angle_{j}"][frame.index] for j in range(1, 7)]
            info = frame_info(
                sc,
                scene_state_from_columns(sc, frames, frame.index),
                encoder_angles(sc.chaser.encoders, joints),
            )
            t_frame = time.perf_counter()
            m = algorithm.measure(left, right, info)
            total_ms = (time.perf_counter() - t_frame) * 1e3
            results.append((frame.index, m))
            rows.append(
                [
                    frame.index,
                    frame.stamp_ns,
                    frame.stamp_ns + latency_ns,
                    frame.time_s,
                    frame.time_s + sc.vision.latency_s,
                    m.status.value,
                    *_pose_columns(m.T_r1_from_r2),
                    *_pose_columns(m.T_r1_from_cap),
                    *m.corners_left_uv.reshape(-1).tolist(),
                    *m.corners_right_uv.reshape(-1).tolist(),
                    *m.corners_xyz.reshape(-1).tolist(),
                    *[m.timings_ms.get(step, 0.0) for step in STEPS],
                    total_ms,
                ]
            )
            bar.update(1)
    return rows, results


def _write_vision_bag(
    path: Path,
    frames: dict[str, np.ndarray],
    results: list[tuple[int, SupportMeasurement]],
    epoch_ns: int,
) -> None:
    """Measured poses (ok frames) and the truth at the same stamps, frame_id r1."""
    with open_bag(path, epoch_ns) as bag:
        for topic in (
            "/vision/target_pose",
            "/vision/capture_pose",
            "/truth/target_pose",
            "/truth/capture_pose",
        ):
            bag.add(topic, POSE_STAMPED)
        for index, m in results:
            ns = bag.stamp(int(frames["stamp_ns"][index]))
            for name, prefix in (("target", "r1_r2"), ("capture", "r1_cap")):
                p = np.array([frames[f"{prefix}_position_{c}"][index] for c in "xyz"])
                q = np.array([frames[f"{prefix}_quat_{c}"][index] for c in "wxyz"])
                bag.write(f"/truth/{name}_pose", ns, pose_stamped(ns, "r1", p, q))
            if m.ok:
                for name, T in (("target", m.T_r1_from_r2), ("capture", m.T_r1_from_cap)):
                    pos_q = _pose_columns(T)
                    bag.write(
                        f"/vision/{name}_pose",
                        ns,
                        pose_stamped(ns, "r1", np.array(pos_q[:3]), np.array(pos_q[3:])),
                    )
