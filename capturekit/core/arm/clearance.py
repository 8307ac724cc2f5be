"""The arm's clearance model: spheres along links and fingers against the target's boxes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.config.scenario import Scenario
from capturekit.core.spatial.frames import FloatArray, invert_transform
from capturekit.core.spatial.geometry import Solid, SolidKind, target_solids, target_support_frames


@dataclass(frozen=True)
class Box:
    """A box of the clearance model: its pose in its parent's frame and half its size."""

    name: str
    T_parent_from_box: FloatArray
    half: FloatArray


def _capsule_points(p0: FloatArray, p1: FloatArray, radius: float, spacing: float) -> FloatArray:
    """Sphere centres along a segment, inset by the radius at both ends (a capsule that
    ends where the cylinder does)."""
    d = p1 - p0
    length = float(np.linalg.norm(d))
    inset = min(radius, 0.5 * length)
    a, b = p0 + d / max(length, 1e-12) * inset, p1 - d / max(length, 1e-12) * inset
    n = max(2, math.ceil(float(np.linalg.norm(b - a)) / spacing) + 1)
    out: FloatArray = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    return out


def _box_distance(points: FloatArray, box: Box) -> FloatArray:
    """Distance of points (..., 3) in the box's parent frame to the box (negative inside)."""
    R, t = box.T_parent_from_box[:3, :3], box.T_parent_from_box[:3, 3]
    local = np.abs((points - t) @ R) - box.half
    outside = np.linalg.norm(np.maximum(local, 0.0), axis=-1)
    inside = np.minimum(local.max(axis=-1), 0.0)
    out: FloatArray = outside + inside
    return out


def _boxes_of(solids: list[Solid]) -> list[Box]:
    boxes = []
    for s in solids:
        if s.kind is not SolidKind.BOX:
            raise ValueError(f"clearance model: {s.name} is not a box")
        boxes.append(Box(s.name, s.T_body_from_solid, 0.5 * np.asarray(s.size, dtype=float)))
    return boxes


@dataclass(frozen=True)
class Clearance:
    """Smallest distances of the arm model from the target and from the base (m)."""

    target_m: float
    base_m: float
    grasped_bar_m: float  # from the solid the gripper closes on
    other_target_m: float  # from the rest of the target

    @classmethod
    def worst_of(cls, clearances: list[Clearance]) -> Clearance:
        """Each distance's minimum over ``clearances`` (e.g. the samples of a path)."""
        return cls(
            target_m=min(c.target_m for c in clearances),
            base_m=min(c.base_m for c in clearances),
            grasped_bar_m=min(c.grasped_bar_m for c in clearances),
            other_target_m=min(c.other_target_m for c in clearances),
        )


@dataclass(frozen=True)
class ArmSpheres:
    """The arm's spheres: centres in their link's frame, radii, link index (0–5) and the
    capsule (one line of spheres along a cylinder or a finger) each belongs to."""

    centres_in_link: FloatArray  # (N, 3)
    radii: FloatArray  # (N,)
    link: NDArray[np.int_]  # (N,)
    capsule: NDArray[np.int_]  # (N,)


class ClearanceModel:
    """Spheres along the arm's links and fingers against the target's and the base's boxes.

    Each link cylinder of ``core.geometry.chaser_solids`` becomes a capsule of spheres 1 cm
    apart; each finger three lines of spheres of its half-thickness. The distances are
    those of the sphere surfaces to the boxes, exact up to the sampling (≤ 1 mm here). The
    base is checked against links 2–6 (link 1 is the shoulder module on it).
    """

    def __init__(self, scenario: Scenario, spacing_m: float = 0.01):
        chaser, target = scenario.chaser, scenario.target
        arm = ArmGeometry.from_config(chaser)
        ends = [*(T0[:3, 3] for T0 in arm.T_parent_from_joint_zero[1:]), arm.T_link6_from_ee[:3, 3]]
        T_link6_from_ee = arm.T_link6_from_ee
        g = chaser.gripper
        palm = (
            T_link6_from_ee[:3, :3] @ np.array([0.0, 0.0, -g.palm_offset]) + T_link6_from_ee[:3, 3]
        )
        ends[-1] = palm
        pts: list[FloatArray] = []
        radii, link = [], []
        for i, (lk, com, end) in enumerate(
            zip(chaser.arm.links, arm.com_in_link, ends, strict=True)
        ):
            for p0, p1 in ((np.zeros(3), np.asarray(com)), (np.asarray(com), end)):
                if np.linalg.norm(p1 - p0) < 1e-6:
                    continue
                c = _capsule_points(p0, p1, lk.radius, spacing_m)
                pts.append(c)
                radii.append(np.full(len(c), lk.radius))
                link.append(np.full(len(c), i))
        half_t = 0.5 * g.finger_thickness
        y_mid = g.finger_gap + half_t
        for side in (-1.0, 1.0):
            for x in np.linspace(-0.5 * g.finger_width + half_t, 0.5 * g.finger_width - half_t, 3):
                a = np.array([x, side * y_mid, -g.palm_offset])
                b = a + np.array([0.0, 0.0, g.finger_length])
                c = _capsule_points(a, b, half_t, spacing_m)
                c = c @ T_link6_from_ee[:3, :3].T + T_link6_from_ee[:3, 3]
                pts.append(c)
                radii.append(np.full(len(c), half_t))
                link.append(np.full(len(c), 5))
        self.arm = arm
        self._pts_local = np.vstack(pts)
        self._radii = np.concatenate(radii)
        self._link = np.concatenate(link).astype(int)
        self._capsule = np.concatenate([np.full(len(c), k) for k, c in enumerate(pts)])
        self._base_mask = self._link >= 1
        self._base_box = Box("base", np.eye(4), 0.5 * np.asarray(chaser.base.size, dtype=float))
        self.target_boxes = _boxes_of(target_solids(target))
        # The solid the gripper closes on: the one nearest Σ_Cap's origin.
        cap = target_support_frames(target).T_points_from_cap[:3, 3]
        d = [float(_box_distance(cap[None, :], b)[0]) for b in self.target_boxes]
        self.grasped_index = int(np.argmin(d))

    @property
    def n_spheres(self) -> int:
        return len(self._radii)

    @property
    def spheres(self) -> ArmSpheres:
        """The spheres (read-only views), for ``core.arm.clearance_screen``."""
        out = ArmSpheres(
            self._pts_local.view(), self._radii.view(), self._link.view(), self._capsule.view()
        )
        for a in (out.centres_in_link, out.radii, out.link, out.capsule):
            a.flags.writeable = False
        return out

    @property
    def base_box(self) -> Box:
        return self._base_box

    def sphere_centres(self, joint_angles_rad: ArrayLike) -> FloatArray:
        """(n, N, 3) sphere centres in the base frame for joint rows (n, 6)."""
        q = np.atleast_2d(np.asarray(joint_angles_rad, dtype=float))
        Ts = self.arm.link_transforms_batch(q)  # (n, 6, 4, 4)
        T = Ts[:, self._link]  # (n, N, 4, 4)
        R, t = T[..., :3, :3], T[..., :3, 3]
        out: FloatArray = np.einsum("nkij,kj->nki", R, self._pts_local) + t
        return out

    def clearance(
        self, joint_angles_rad: ArrayLike, T_base_from_target: ArrayLike
    ) -> list[Clearance]:
        """Clearances for each joint row, the target at ``T_base_from_target`` — one (4, 4)
        for all rows or (n, 4, 4), one per row."""
        P = self.sphere_centres(joint_angles_rad)
        n = P.shape[0]
        T_bt = np.asarray(T_base_from_target, dtype=float)
        if T_bt.ndim == 2:
            T_bt = np.broadcast_to(T_bt, (n, 4, 4))
        T_tb = invert_transform(T_bt)
        P_t = np.einsum("nij,nkj->nki", T_tb[:, :3, :3], P) + T_tb[:, None, :3, 3]
        d_t = np.stack([_box_distance(P_t, b) - self._radii for b in self.target_boxes])
        d_base = _box_distance(P[:, self._base_mask], self._base_box) - self._radii[self._base_mask]
        grasped = d_t[self.grasped_index].min(axis=1)
        others = np.delete(d_t, self.grasped_index, axis=0).min(axis=(0, 2))
        return [
            Clearance(
                target_m=float(min(grasped[k], others[k])),
                base_m=float(d_base[k].min()),
                grasped_bar_m=float(grasped[k]),
                other_target_m=float(others[k]),
            )
            for k in range(n)
        ]
