"""Stage ``import``: a user's stereo recording (ROS 1 or ROS 2) as a run folder.

Writes ``images`` (the pairs as mono8 on capturekit's topics), ``frames.parquet`` and
``calibration.json``, so that ``measure``, ``bench vision`` and ``report`` run on it as on
rendered images. Mission time 0 is the first pair's stamp (the epoch in the bag's
metadata and the tables'). The calibration comes from the recording's ``camera_info``
(intrinsics, distortion, baseline from the right projection matrix; the left camera at
the scenario's ``cameras.base_left`` mount) or from a capturekit ``calibration.json``.
With a ground-truth pose topic (Σ_R2 in Σ_R1), ``frames.parquet`` carries the truth
interpolated at each image; without, its pose columns are NaN. The scene columns (base,
target, joints) that tell the algorithms the lighting are the scenario's initial scene,
with the target placed by the truth where there is one.
"""

from __future__ import annotations

import datetime
import itertools
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import T_r1_from_camera, initial_state
from capturekit.core.mission.tf_tree import camera_frame_id
from capturekit.core.mission.vision_frames import frame_columns
from capturekit.core.spatial.frames import (
    invert_transform,
    quat_wxyz_from_rotation,
    rotation_from_quat_wxyz,
    transform,
)
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.errors import ArtifactError
from capturekit.io import catalog, manifest
from capturekit.io.atomic import ensure_run_folder
from capturekit.io.calibration import read_calibration, write_calibration
from capturekit.io.parquet import write_table
from capturekit.io.recording import (
    CameraInfo,
    RecordedPair,
    RecordedPose,
    Recording,
    StereoTopics,
)
from capturekit.io.ros_messages import camera_info_message, image_message
from capturekit.io.rosbag import STEREO_TOPICS, add_stereo_topics, open_bag
from capturekit.io.scenario_file import write_scenario
from capturekit.stages._common import (
    IMPORTED_KEY,
    StageEntry,
    Staging,
    progress,
    record_stages,
    staging,
)

log = logging.getLogger(__name__)

IMAGES_BAG = catalog.IMAGES_BAG.path
FRAMES_PARQUET = catalog.FRAMES_PARQUET.path
CALIBRATION_JSON = catalog.CALIBRATION_JSON.path
SCENARIO_TOML = catalog.SCENARIO_TOML.path


@dataclass(frozen=True)
class ImportConfig:
    """Inputs of ``import_recording``; ``calibration`` (a calibration.json) replaces the
    recording's camera_info."""

    scenario: Scenario
    run_dir: Path
    recording: Path
    topics: StereoTopics
    calibration: Path | None = None
    max_skew_ms: float = 1.0
    quiet: bool = False


@dataclass(frozen=True)
class ImportResult:
    run_dir: Path
    pairs: int
    with_truth: bool
    epoch_utc: str
    wall_time_s: float


def _calibration_from_info(sc: Scenario, left: CameraInfo, right: CameraInfo) -> StereoCalibration:
    """The stereo record of two CameraInfo: K and D of each, the baseline from the right
    P (Tx = −fx·B, ROS's convention for a rectified pair), the left at its mount."""
    if right.P[0, 0] <= 0.0 or right.P[0, 3] >= 0.0:
        raise ArtifactError(
            f"right camera_info: P[0][3] = {right.P[0, 3]} gives no baseline "
            "(expected Tx = -fx * baseline < 0); pass --calibration FILE"
        )
    baseline = -right.P[0, 3] / right.P[0, 0]
    T_left = T_r1_from_camera(sc, "base_left")
    T_right = T_left @ transform(np.eye(3), [baseline, 0.0, 0.0])
    return StereoCalibration.from_parts(
        left.K, right.K, T_left, T_right, dist_left=left.dist, dist_right=right.dist
    )


def _truth_at(poses: list[RecordedPose], stamps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Σ_R2 in Σ_R1 at each stamp: positions (n, 3), quats_wxyz (n, 4); linear and slerp
    between the recorded poses, NaN outside them."""
    n = stamps_ns.size
    pos, quat = np.full((n, 3), np.nan), np.full((n, 4), np.nan)
    if len(poses) < 2:
        return pos, quat
    t = np.array([p.stamp_ns for p in poses], dtype=np.int64)
    inside = (stamps_ns >= t[0]) & (stamps_ns <= t[-1])
    if not inside.any():
        return pos, quat
    rel = (t - t[0]) * 1e-9
    query = (stamps_ns[inside] - t[0]) * 1e-9
    p = np.array([r.position_xyz for r in poses])
    pos[inside] = np.column_stack([np.interp(query, rel, p[:, k]) for k in range(3)])
    rots = rotation_from_quat_wxyz(np.array([r.quat_wxyz for r in poses]))
    quat[inside] = quat_wxyz_from_rotation(Slerp(rel, rots)(query))
    return pos, quat


def _frame_table(
    sc: Scenario, stamps_ns: np.ndarray, epoch_ns: int, poses: list[RecordedPose]
) -> dict[str, np.ndarray]:
    n = stamps_ns.size
    r1_r2_p, r1_r2_q = _truth_at(poses, stamps_ns)
    first = initial_state(sc)
    T_o2_base = first.bodies["base"]
    frames = target_support_frames(sc.target)
    T_base_r1 = ArmGeometry.from_config(sc.chaser).T_base_from_r1
    T_r2_cap = invert_transform(frames.T_points_from_r2) @ frames.T_points_from_cap
    T_target_r2 = frames.T_points_from_r2
    cols: dict[str, np.ndarray] = {
        "frame": np.arange(n),
        "stamp_ns": stamps_ns - epoch_ns,
        "time": (stamps_ns - epoch_ns) * 1e-9,
    }
    cap_p, cap_q = np.full((n, 3), np.nan), np.full((n, 4), np.nan)
    tgt_p = np.tile(first.bodies["target"][:3, 3], (n, 1))
    tgt_q = np.tile(
        quat_wxyz_from_rotation(Rotation.from_matrix(first.bodies["target"][:3, :3])), (n, 1)
    )
    for i in np.flatnonzero(np.isfinite(r1_r2_p[:, 0])):
        T_r1_r2 = transform(rotation_from_quat_wxyz(r1_r2_q[i]).as_matrix(), r1_r2_p[i])
        T_r1_cap = T_r1_r2 @ T_r2_cap
        cap_p[i], cap_q[i] = (
            T_r1_cap[:3, 3],
            quat_wxyz_from_rotation(Rotation.from_matrix(T_r1_cap[:3, :3])),
        )
        T_o2_target = T_o2_base @ T_base_r1 @ T_r1_r2 @ invert_transform(T_target_r2)
        tgt_p[i] = T_o2_target[:3, 3]
        tgt_q[i] = quat_wxyz_from_rotation(Rotation.from_matrix(T_o2_target[:3, :3]))
    base_q = quat_wxyz_from_rotation(Rotation.from_matrix(T_o2_base[:3, :3]))
    theta0 = np.radians(sc.chaser.arm.initial_joint_angles_deg)
    for name, values in (
        ("r1_r2_position", r1_r2_p),
        ("r1_cap_position", cap_p),
        ("base_position", np.tile(T_o2_base[:3, 3], (n, 1))),
        ("target_position", tgt_p),
    ):
        for k, c in enumerate("xyz"):
            cols[f"{name}_{c}"] = values[:, k]
    for name, values in (
        ("r1_r2_quat", r1_r2_q),
        ("r1_cap_quat", cap_q),
        ("base_quat", np.tile(base_q, (n, 1))),
        ("target_quat", tgt_q),
    ):
        for k, c in enumerate("wxyz"):
            cols[f"{name}_{c}"] = values[:, k]
    for j in range(6):
        cols[f"joint_angle_{j + 1}"] = np.full(n, theta0[j])
    return cols


def _iso(epoch_ns: int) -> str:
    when = datetime.datetime.fromtimestamp(epoch_ns // 1_000_000_000, datetime.timezone.utc)
    frac = epoch_ns % 1_000_000_000
    text = when.strftime("%Y-%m-%dT%H:%M:%S")
    return f"{text}.{frac:09d}Z" if frac else f"{text}Z"


def _choose_calibration(
    config: ImportConfig, infos: tuple[CameraInfo, CameraInfo] | None
) -> tuple[StereoCalibration, dict[str, str]]:
    """The calibration file given, else the recording's camera_info: (calibration, its
    provenance)."""
    if config.calibration is not None:
        calib = read_calibration(config.calibration)
        return calib, {"source": "file", "file": str(config.calibration)}
    if infos is not None:
        calib = _calibration_from_info(config.scenario, *infos)
        return calib, {"source": "camera_info", "recording": str(config.recording)}
    raise ArtifactError(
        f"{config.recording}: no calibration: give --camera-info LEFT,RIGHT or --calibration FILE"
    )


def _check_image_size(config: ImportConfig, pair: RecordedPair) -> None:
    cams = config.scenario.cameras
    h, w = pair.left.shape
    if (w, h) != (cams.width_px, cams.height_px) or pair.right.shape != (h, w):
        raise ArtifactError(
            f"{config.recording}: images of {w}×{h} px, the scenario's cameras "
            f"are {cams.width_px}×{cams.height_px} (--set cameras.width_px={w} "
            f"--set cameras.height_px={h})"
        )


def _write_images_bag(
    config: ImportConfig, rec: Recording, path: Path, calib: StereoCalibration
) -> tuple[list[int], int]:
    """The recording's stereo pairs as an images bag at ``path``, with their camera_info:
    (the pairs' stamps in ns, the epoch: the first pair's stamp)."""
    P_left = np.hstack([calib.K_left, np.zeros((3, 1))])
    P_right = np.hstack(
        [calib.K_right, np.array([[-calib.K_right[0, 0] * calib.baseline_m], [0.0], [0.0]])]
    )
    stamps: list[int] = []
    skew_ns = round(config.max_skew_ms * 1e6)
    pairs = rec.pairs(skew_ns)
    first = next(pairs, None)
    if first is None:
        raise ArtifactError(
            f"{config.recording}: no stereo pair on {config.topics.left} and "
            f"{config.topics.right} within {config.max_skew_ms} ms"
        )
    epoch_ns = first.stamp_ns
    with (
        open_bag(path, epoch_ns) as bag,
        progress(rec.count(config.topics.left), "import", "pair", config.quiet) as bar,
    ):
        add_stereo_topics(bag)
        for p in itertools.chain([first], pairs):
            _check_image_size(config, p)
            h, w = p.left.shape
            ns = p.stamp_ns  # the recording's own stamps: epoch + mission time
            for side, img, P in (("left", p.left, P_left), ("right", p.right, P_right)):
                image_topic, info_topic = STEREO_TOPICS[side]
                frame_id = camera_frame_id(f"base_{side}")
                bag.write(image_topic, ns, image_message(ns, frame_id, img))
                K = calib.K_left if side == "left" else calib.K_right
                bag.write(info_topic, ns, camera_info_message(ns, frame_id, w, h, K, P))
            stamps.append(ns)
            bar.update(1)
    return stamps, epoch_ns


def _frames_meta(config: ImportConfig, stamps_ns: np.ndarray, epoch_utc: str) -> dict[str, Any]:
    sc = config.scenario
    return {
        "scenario": sc.scenario.name,
        "scenario_sha256": sc.digest(),
        "seed": sc.seed,
        "vision_rate_hz": float(1.0 / np.median(np.diff(stamps_ns * 1e-9)))
        if stamps_ns.size > 1
        else sc.vision.rate_hz,
        "epoch_utc": epoch_utc,
        "recording": str(config.recording),
        "truth": config.topics.truth_pose,
    }


def _record_stages(
    config: ImportConfig,
    run_dir: Path,
    pairs: int,
    wall: float,
    source: dict[str, str],
    staged: Staging,
) -> None:
    """The artifacts are those of render, calibrate and simulate (the scenario alone), so
    they are recorded as theirs, with where they came from (``IMPORTED_KEY``: measure,
    bench vision and report read them as such; ``capturekit run`` does not simulate over
    them), and committed with the three entries in one step."""
    imported = {IMPORTED_KEY: str(config.recording), "pairs": pairs}
    record_stages(
        run_dir,
        config.scenario,
        [
            StageEntry("render", (IMAGES_BAG, FRAMES_PARQUET), wall, imported),
            StageEntry("calibrate", (CALIBRATION_JSON,), 0.0, source),
            StageEntry("simulate", (SCENARIO_TOML,), 0.0, imported),
        ],
        staged=staged,
    )


def import_recording(config: ImportConfig) -> ImportResult:
    """Bring a stereo recording into a run folder: images, frames.parquet, calibration.json.

    The recording, its topics and the calibration are read before any work; the outputs
    are staged and committed with their manifest entries in one step (``io.atomic``)."""
    sc = config.scenario
    t0 = time.perf_counter()
    with Recording(config.recording, config.topics) as rec:
        calib, source = _choose_calibration(config, rec.camera_info())
        poses = rec.poses()
        if config.topics.truth_pose is not None and len(poses) < 2:
            raise ArtifactError(
                f"{config.recording}: {config.topics.truth_pose}: fewer than 2 poses"
            )
        run_dir = ensure_run_folder(config.run_dir)
        manifest.read_manifest(run_dir)  # a malformed manifest fails here, before any work
        with staging(run_dir, "import") as staged:
            stamps, epoch_ns = _write_images_bag(config, rec, staged.path(IMAGES_BAG), calib)
            epoch_utc = _iso(epoch_ns)
            stamps_ns = np.asarray(stamps, dtype=np.int64)
            write_table(
                staged.path(FRAMES_PARQUET),
                _frame_table(sc, stamps_ns, epoch_ns, poses),
                frame_columns(),
                catalog.FRAMES_PARQUET.schema_id,
                _frames_meta(config, stamps_ns, epoch_utc),
            )
            write_calibration(staged.path(CALIBRATION_JSON), calib, {"provenance": source})
            write_scenario(staged.path(SCENARIO_TOML), sc)  # what report renders the scene with
            wall = time.perf_counter() - t0
            _record_stages(config, run_dir, int(stamps_ns.size), wall, source, staged)
    log.info("imported %d stereo pairs from %s", stamps_ns.size, config.recording)
    return ImportResult(run_dir, int(stamps_ns.size), bool(poses), epoch_utc, wall)
