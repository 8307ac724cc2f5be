"""The TF tree of a run: which frame hangs from which, and their poses over time.

o2 → base → link1 … link6 → ee, o2 → target → r2 / cap, base → r1 → cameras (their
optical frames, ``camera_base_left_optical_frame`` …). The stage
``simulate`` writes it to truth.bag, ``replay`` to closed_loop.bag (through ``io.rosbag``
and ``io.rosbag_closed_loop``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.camera.pinhole import T_parent_from_camera
from capturekit.core.config.scenario import MountFrame, Scenario
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.spatial.frames import FloatArray, invert_transform, quat_wxyz_from_rotation
from capturekit.core.spatial.geometry import target_support_frames

DynamicFrames = dict[str, tuple[str, FloatArray, FloatArray]]
"""child → (parent, positions_xyz (n, 3), quats_wxyz (n, 4)): one pose per truth row."""


@dataclass(frozen=True)
class StaticFrame:
    """A fixed transform for /tf_static: ``child`` in ``parent``."""

    parent: str
    child: str
    position_xyz: np.ndarray
    quat_wxyz: np.ndarray


def camera_frame_id(camera: str) -> str:
    """The TF frame of a camera (``base_left`` …): its optical frame (x right, y down, z
    along the line of sight), named with REP 103's ``_optical_frame`` suffix."""
    return f"camera_{camera}_optical_frame"


def _pose_series(T: FloatArray) -> tuple[FloatArray, FloatArray]:
    return T[..., :3, 3], quat_wxyz_from_rotation(Rotation.from_matrix(T[..., :3, :3]))


def _static(parent: str, child: str, T: FloatArray) -> StaticFrame:
    p, q = _pose_series(T)
    return StaticFrame(parent, child, p, q)


def tf_tree(scenario: Scenario, truth: TruthTrajectory) -> tuple[DynamicFrames, list[StaticFrame]]:
    """The moving frames (one pose per truth row) and the fixed ones of a run."""
    arm = ArmGeometry.from_config(scenario.chaser)
    T_base_from_links = arm.link_transforms_batch(truth.joint_angles_rad)
    dynamic: DynamicFrames = {
        "base": ("o2", truth.base_position_xyz, truth.base_quat_wxyz),
        "target": ("o2", truth.target_position_xyz, truth.target_quat_wxyz),
    }
    parent = "base"
    T_prev = np.broadcast_to(np.eye(4), T_base_from_links[:, 0].shape)
    for i in range(6):
        T_rel = invert_transform(T_prev) @ T_base_from_links[:, i]
        dynamic[f"link{i + 1}"] = (parent, *_pose_series(T_rel))
        parent, T_prev = f"link{i + 1}", T_base_from_links[:, i]

    frames = target_support_frames(scenario.target)
    statics = [
        _static("base", "r1", arm.T_base_from_r1),
        _static("link6", "ee", arm.T_link6_from_ee),
        _static("target", "r2", frames.T_points_from_r2),
        _static("target", "cap", frames.T_points_from_cap),
    ]
    cams = scenario.cameras
    for name in ("base_left", "base_right", "ee_left", "ee_right"):
        mount = getattr(cams, name)
        parent = "r1" if mount.parent is MountFrame.R1 else "ee"
        statics.append(_static(parent, camera_frame_id(name), T_parent_from_camera(mount)))
    return dynamic, statics
