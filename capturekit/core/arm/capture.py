"""The capture point seen from the end-effector (Eqs. 38–44) and the grasp pose.

The base stereo vision measures Σ_Cap in Σ_R1; the arm needs it in Σ_E. With the joint
angles Θ, Eqs. 38–41 give Σ_E in the base frame (``ArmGeometry.T_base_from_ee``, the
chain of Table I), Eq. 44 places Σ_R1 in the base frame, and Eq. 42–43 chain them:

    ᴱT_Cap = (⁰T_E)⁻¹ · ⁰T_R1 · ᴿ¹T̂_Cap.

The grasp pose is Σ_E in Σ_Cap at the grasp (``capture.ee_in_cap_*``): with the paper's
scenario Σ_E sits on Σ_Cap's origin, the tool axis z_E along o_Cap. The pre-grasp pose is
the grasp pose moved back along −z_E by a standoff, from where the gripper closes in
straight along its axis.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.config.scenario import CaptureConfig, ChaserConfig, Scenario
from capturekit.core.spatial.frames import (
    FloatArray,
    invert_transform,
    transform,
    transform_from_pose,
)


def T_ee_from_cap(
    arm: ArmGeometry, joint_angles_rad: ArrayLike, T_r1_from_cap: ArrayLike
) -> FloatArray:
    """Σ_Cap in Σ_E from the base stereo measurement and the joint angles (Eqs. 42–44)."""
    T_base_from_ee = arm.T_base_from_ee(joint_angles_rad)  # ⁰T_E, Eqs. 38–41
    return invert_transform(T_base_from_ee) @ arm.T_base_from_r1 @ np.asarray(T_r1_from_cap)


def T_cap_from_grasp(capture: CaptureConfig) -> FloatArray:
    """Σ_E in Σ_Cap at the grasp (``capture.ee_in_cap_position``, ``_attitude_deg``)."""
    return transform_from_pose(capture.ee_in_cap_position, capture.ee_in_cap_attitude_deg)


def T_cap_from_pregrasp(T_cap_from_grasp_pose: ArrayLike, standoff_m: float) -> FloatArray:
    """The grasp pose moved back by ``standoff_m`` along its own −z_E (the tool axis)."""
    return np.asarray(T_cap_from_grasp_pose) @ transform(np.eye(3), [0.0, 0.0, -standoff_m])


def desired_ee_in_base(
    arm: ArmGeometry, T_r1_from_cap: ArrayLike, T_cap_from_ee: ArrayLike
) -> FloatArray:
    """Where Σ_E must be in the base frame for Σ_Cap (in Σ_R1) to be at ``T_cap_from_ee``."""
    return arm.T_base_from_r1 @ np.asarray(T_r1_from_cap) @ np.asarray(T_cap_from_ee)


def grasp_error(T_cap_from_ee: ArrayLike, T_cap_from_grasp_pose: ArrayLike) -> FloatArray:
    """6-vector [position of Σ_E minus the grasp point; rotation vector of R_grasp⁻¹ R_E],
    both in Σ_Cap axes: zero at the grasp (the end-effector error of Fig. 19)."""
    T = np.asarray(T_cap_from_ee, dtype=float)
    G = np.asarray(T_cap_from_grasp_pose, dtype=float)
    dR = T[:3, :3] @ G[:3, :3].T  # rotation taking the grasp attitude to Σ_E's, Σ_Cap axes
    return np.concatenate([T[:3, 3] - G[:3, 3], Rotation.from_matrix(dR).as_rotvec()])


def chaser_com_in_base(chaser: ChaserConfig, joint_angles_rad: ArrayLike) -> FloatArray:
    """The whole chaser's CM in the base frame (base and links of Table I)."""
    arm = ArmGeometry.from_config(chaser)
    total = chaser.base.mass
    moment = np.zeros(3)
    for T, link, com in zip(
        arm.link_transforms(joint_angles_rad), chaser.arm.links, arm.com_in_link, strict=True
    ):
        moment += link.mass * (T[:3, :3] @ com + T[:3, 3])
        total += link.mass
    out: FloatArray = moment / total
    return out


def chaser_state_at_rendezvous(scenario: Scenario) -> dict[str, list[float]]:
    """The chaser's initial state (``chaser.initial.*`` values) that puts Σ_R1 at the
    desired rendezvous pose (Eq. 49) relative to the target's initial pose, moving with the
    target as one rigid body (same angular rate; the system CM with the target's velocity
    field there), the arm at Θ0. For runs that start at the capture."""
    from capturekit.core.spatial.frames import euler_zyx_deg, rotation_from_euler_zyx_deg
    from capturekit.core.spatial.geometry import target_support_frames

    ti, ap = scenario.target.initial, scenario.approach
    T_o2_from_target = transform_from_pose(ti.position, ti.attitude_deg)
    frames = target_support_frames(scenario.target)
    T_r1_from_r2 = transform_from_pose(ap.desired_position, ap.desired_attitude_deg)
    arm = ArmGeometry.from_config(scenario.chaser)
    T_o2_from_base = (
        T_o2_from_target
        @ frames.T_points_from_r2
        @ invert_transform(T_r1_from_r2)
        @ invert_transform(arm.T_base_from_r1)
    )
    theta0 = np.radians(scenario.chaser.arm.initial_joint_angles_deg)
    com = (
        T_o2_from_base[:3, :3] @ chaser_com_in_base(scenario.chaser, theta0) + T_o2_from_base[:3, 3]
    )
    w = np.radians(ti.rate_deg_s)
    v = np.asarray(ti.velocity, dtype=float) + np.cross(w, com - np.asarray(ti.position))
    att = euler_zyx_deg(Rotation.from_matrix(T_o2_from_base[:3, :3]))
    assert np.allclose(rotation_from_euler_zyx_deg(att).as_matrix(), T_o2_from_base[:3, :3])
    return {
        "position": T_o2_from_base[:3, 3].tolist(),
        "attitude_deg": att.tolist(),
        "velocity": v.tolist(),
        "rate_deg_s": list(ti.rate_deg_s),
    }
