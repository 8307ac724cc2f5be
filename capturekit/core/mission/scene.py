"""Poses of everything the cameras see, from one instant of the ground truth."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.camera.pinhole import T_parent_from_camera
from capturekit.core.config.scenario import CameraMount, ChaserConfig, MountFrame, Scenario
from capturekit.core.spatial.frames import (
    FloatArray,
    quat_wxyz_from_rotation,
    rotation_from_euler_zyx_deg,
    rotation_from_quat_wxyz,
    transform,
)

CAMERA_NAMES = ("base_left", "base_right", "ee_left", "ee_right")


@dataclass(frozen=True)
class SceneState:
    """Body poses in Σ_O2 (keys: target, base, link1 … link6) and camera poses in Σ_O2."""

    bodies: dict[str, FloatArray]
    cameras: dict[str, FloatArray]


@lru_cache(maxsize=16)
def _arm_geometry(chaser: ChaserConfig) -> ArmGeometry:
    """The arm's geometry of a (frozen, hashable) chaser configuration, built once: a
    scene is made per image (~0.2 ms to build it, against ~5 µs to hash the key)."""
    return ArmGeometry.from_config(chaser)


@lru_cache(maxsize=64)
def _mount_transform(mount: CameraMount) -> FloatArray:
    """``T_parent_from_camera`` of a mount, once per mount (read-only: shared)."""
    T = T_parent_from_camera(mount)
    T.setflags(write=False)
    return T


def scene_state(
    scenario: Scenario,
    base_position_xyz: ArrayLike,
    base_quat_wxyz: ArrayLike,
    joint_angles_rad: ArrayLike,
    target_position_xyz: ArrayLike,
    target_quat_wxyz: ArrayLike,
) -> SceneState:
    """Body and camera poses at one instant."""
    arm = _arm_geometry(scenario.chaser)
    T_o2_from_base = transform(
        rotation_from_quat_wxyz(base_quat_wxyz).as_matrix(), base_position_xyz
    )
    T_o2_from_target = transform(
        rotation_from_quat_wxyz(target_quat_wxyz).as_matrix(), target_position_xyz
    )
    links = arm.link_transforms(joint_angles_rad)
    bodies = {"target": T_o2_from_target, "base": T_o2_from_base}
    for i, T in enumerate(links):
        bodies[f"link{i + 1}"] = T_o2_from_base @ T
    T_o2_from_r1 = T_o2_from_base @ arm.T_base_from_r1
    T_o2_from_ee = T_o2_from_base @ links[-1] @ arm.T_link6_from_ee
    cams = scenario.cameras
    cameras = {}
    for name in CAMERA_NAMES:
        mount = getattr(cams, name)
        parent = T_o2_from_r1 if mount.parent is MountFrame.R1 else T_o2_from_ee
        cameras[name] = parent @ _mount_transform(mount)
    return SceneState(bodies, cameras)


def scene_state_from_columns(
    scenario: Scenario, cols: Mapping[str, np.ndarray], row: int
) -> SceneState:
    """The scene at one row of a table with truth columns (truth.parquet, frames.parquet)."""
    return scene_state(
        scenario,
        [cols[f"base_position_{c}"][row] for c in "xyz"],
        [cols[f"base_quat_{c}"][row] for c in "wxyz"],
        [cols[f"joint_angle_{k}"][row] for k in range(1, 7)],
        [cols[f"target_position_{c}"][row] for c in "xyz"],
        [cols[f"target_quat_{c}"][row] for c in "wxyz"],
    )


def T_r1_from_camera(scenario: Scenario, name: str) -> FloatArray:
    """A base camera's optical frame in Σ_R1 (the stereo world frame Σ_W)."""
    mount = getattr(scenario.cameras, name)
    if mount.parent is not MountFrame.R1:
        raise ValueError(f"{name} is not mounted on Σ_R1")
    return T_parent_from_camera(mount)


def initial_state(scenario: Scenario) -> SceneState:
    """The scene at t = 0 from the scenario's initial conditions (Eqs. 12–15)."""
    ci, ti = scenario.chaser.initial, scenario.target.initial
    return scene_state(
        scenario,
        ci.position,
        quat_wxyz_from_rotation(rotation_from_euler_zyx_deg(ci.attitude_deg)),
        np.radians(scenario.chaser.arm.initial_joint_angles_deg),
        ti.position,
        quat_wxyz_from_rotation(rotation_from_euler_zyx_deg(ti.attitude_deg)),
    )
