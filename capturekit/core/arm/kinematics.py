"""Kinematics of the chaser's 6-DOF arm from Table I, independent of the simulator.

Yoshida's notation (ref. 3): in link frame i, ``a_i`` runs from joint i to the link's CM
and ``b_i`` from the CM to joint i+1 (for link 6: to the end-effector frame Σ_E);
``b_0`` runs from the base CM to joint 1. Joint i turns link i about the z axis of link
frame i, whose origin is on the joint. At θ_i = 0, frame i is rotated from frame i-1 by the
link's ``zero_rotation_deg``: this fixes the joint axes (Fig. 4 is not in the text).

This chain serves the capture planning (Eqs. 38–44) and checks DART's model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.config.scenario import ChaserConfig
from capturekit.core.spatial.frames import (
    FloatArray,
    invert_transform,
    rotation_from_euler_zyx_deg,
    transform,
)


@dataclass(frozen=True)
class ArmGeometry:
    """Constant parts of the chain: joint placements at θ = 0 and link CM offsets."""

    T_parent_from_joint_zero: tuple[FloatArray, ...]  # 6 × (4, 4): joint i frame at θ_i = 0
    com_in_link: tuple[FloatArray, ...]  # 6 × (3,): a_i
    T_link6_from_ee: FloatArray  # (4, 4): Σ_E in link frame 6
    T_base_from_r1: FloatArray  # (4, 4): Eq. 44

    @classmethod
    def from_config(cls, chaser: ChaserConfig) -> ArmGeometry:
        links = chaser.arm.links
        placements = []
        offset = np.asarray(chaser.base.joint1_offset, dtype=float)
        for link in links:
            R0 = rotation_from_euler_zyx_deg(link.zero_rotation_deg).as_matrix()
            placements.append(transform(R0, offset))
            offset = np.add(link.a, link.b)
        return cls(
            T_parent_from_joint_zero=tuple(placements),
            com_in_link=tuple(np.asarray(link.a, dtype=float) for link in links),
            T_link6_from_ee=transform(np.eye(3), offset),
            T_base_from_r1=transform(np.eye(3), chaser.base.r1_offset),
        )

    def link_transforms(self, joint_angles_rad: ArrayLike) -> list[FloatArray]:
        """``T_base_from_link_i`` for i = 1..6 (base = the base's CM frame)."""
        batch = self.link_transforms_batch(np.asarray(joint_angles_rad, dtype=float)[None, :])
        return [batch[0, i] for i in range(batch.shape[1])]

    def link_transforms_batch(self, joint_angles_rad: ArrayLike) -> FloatArray:
        """(n, 6, 4, 4) ``T_base_from_link_i`` for n joint-angle rows of shape (n, 6)."""
        theta = np.asarray(joint_angles_rad, dtype=float)
        n = theta.shape[0]
        out = np.empty((n, 6, 4, 4))
        T = np.broadcast_to(np.eye(4), (n, 4, 4))
        # Every joint's Rot_z at once (the same cosines and sines as joint by joint).
        c, s = np.cos(theta), np.sin(theta)
        Rz = np.zeros((n, 6, 4, 4))
        Rz[..., 0, 0], Rz[..., 0, 1], Rz[..., 1, 0], Rz[..., 1, 1] = c, -s, s, c
        Rz[..., 2, 2] = Rz[..., 3, 3] = 1.0
        for i, T0 in enumerate(self.T_parent_from_joint_zero):
            T = T @ T0 @ Rz[:, i]
            out[:, i] = T
        return out

    def T_base_from_ee(self, joint_angles_rad: ArrayLike) -> FloatArray:
        """End-effector pose in the base CM frame (Eqs. 38–41)."""
        return self.link_transforms(joint_angles_rad)[-1] @ self.T_link6_from_ee

    def T_r1_from_ee(self, joint_angles_rad: ArrayLike) -> FloatArray:
        """End-effector pose in Σ_R1."""
        return invert_transform(self.T_base_from_r1) @ self.T_base_from_ee(joint_angles_rad)

    def chain_points(self, joint_angles_rad: ArrayLike) -> FloatArray:
        """(13, 3) points along the arm in the base frame: joint 1, then each link's CM and
        next joint (the last one is Σ_E's origin). The arm's bars run between them."""
        Ts = self.link_transforms(joint_angles_rad)
        pts = [self.T_parent_from_joint_zero[0][:3, 3]]
        ends = [
            *(T0[:3, 3] for T0 in self.T_parent_from_joint_zero[1:]),
            self.T_link6_from_ee[:3, 3],
        ]
        for T, com, end in zip(Ts, self.com_in_link, ends, strict=True):
            pts.append(T[:3, :3] @ com + T[:3, 3])
            pts.append(T[:3, :3] @ end + T[:3, 3])
        return np.asarray(pts)


def pose_error(T_a: FloatArray, T_b: FloatArray) -> FloatArray:
    """6-vector [position difference (m); rotation vector of R_aᵀ R_b (rad)]."""
    from scipy.spatial.transform import Rotation

    dR = T_a[:3, :3].T @ T_b[:3, :3]
    return np.concatenate([T_b[:3, 3] - T_a[:3, 3], Rotation.from_matrix(dR).as_rotvec()])


def solve_ik(
    arm: ArmGeometry, T_base_from_ee_goal: ArrayLike, theta_init_rad: ArrayLike
) -> tuple[FloatArray, float, float]:
    """Joint angles that put Σ_E at the goal (base frame), by damped least squares from
    ``theta_init_rad``; returns (angles, position error m, attitude error rad)."""
    from scipy.optimize import least_squares

    goal = np.asarray(T_base_from_ee_goal, dtype=float)

    def residual(theta: FloatArray) -> FloatArray:
        return pose_error(arm.T_base_from_ee(theta), goal)

    sol = least_squares(
        residual,
        np.asarray(theta_init_rad, dtype=float),
        xtol=1e-14,
        ftol=1e-14,
        gtol=1e-14,
        max_nfev=2000,
    )
    err = residual(sol.x)
    return sol.x, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
