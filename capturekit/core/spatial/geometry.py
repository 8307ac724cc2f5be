"""Solid geometry of the chaser and the target: the one source for physics and rendering.

Every solid is a box or a cylinder placed in its body's frame. DART builds its shapes
from these lists, and the renderer draws the same ones.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.config.scenario import ChaserConfig, TargetConfig
from capturekit.core.spatial.frames import FloatArray, invert_transform, transform
from capturekit.core.target.support import (
    SupportFrames,
    frames_from_corner_points,
    support_corner_points,
)

MATERIAL_RGB: dict[str, tuple[float, float, float]] = {
    "base": (0.8, 0.75, 0.55),
    "arm": (0.85, 0.85, 0.85),
    "bus": (0.75, 0.6, 0.3),
    "panel": (0.1, 0.15, 0.45),
    "support": (0.9, 0.9, 0.9),
}
"""Display colour of each solid material (DART's visual aspects, the URDF's materials)."""


class SolidKind(enum.Enum):
    BOX = "box"
    CYLINDER = "cylinder"  # axis along the solid's local z


@dataclass(frozen=True)
class Solid:
    """A box (``size`` = extents x, y, z) or a cylinder (``size`` = radius, radius, height)."""

    name: str
    kind: SolidKind
    T_body_from_solid: FloatArray
    size: FloatArray
    material: str  # "bus", "panel", "support", "arm", "base"
    feature: str = ""  # the [[target.features]] entry it stands for (its collision shape)


def _frame_along(p0: FloatArray, p1: FloatArray) -> FloatArray:
    """Transform whose z axis runs from p0 to p1, origin at the midpoint."""
    z = p1 - p0
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return transform(np.column_stack([x, y, z]), 0.5 * (p0 + p1))


def panel_root_y(target: TargetConfig) -> float:
    """y of the solar panel's root edge in the target body frame: beside the support's right
    bar (its centre line at Q1–Q2, half a bar width) and the panel's clearance."""
    Q = support_centre_triangle(target)
    return float(max(Q[0, 1], Q[1, 1]) + 0.5 * target.support.bar_width + target.panel.gap)


def support_centre_triangle(target: TargetConfig) -> FloatArray:
    """(3, 3) rows Q1, Q2, Q3 of the support's centre line, target body frame."""
    s = target.support
    return np.array([s.upper_vertex, s.lower_vertex, s.apex], dtype=float)


def target_corner_points(target: TargetConfig) -> FloatArray:
    """True P1–P6 in the target body frame (on the support's centre plane)."""
    return support_corner_points(support_centre_triangle(target), target.support.bar_width)


def target_support_frames(target: TargetConfig) -> SupportFrames:
    """Σ_R2 and Σ_Cap in the target body frame, by Eqs. 18–31 on the true corners."""
    return frames_from_corner_points(target_corner_points(target))


def support_corners_r2(target: TargetConfig) -> FloatArray:
    """(6, 3) the support's corners P1–P6 in Σ_R2 (the target's model, Eqs. 18–20)."""
    T_r2_from_body = invert_transform(target_support_frames(target).T_points_from_r2)
    out: FloatArray = (
        target_corner_points(target) @ T_r2_from_body[:3, :3].T + T_r2_from_body[:3, 3]
    )
    return out


def target_solids(target: TargetConfig) -> list[Solid]:
    """The bus (a box), the unfolded panel on +y, the support's three bars, and the other
    features' collision solids (``core.target.features``), in that order."""
    solids = [Solid("bus", SolidKind.BOX, np.eye(4), np.asarray(target.body_size, float), "bus")]
    Q1, Q2, Q3 = support_centre_triangle(target)
    sup = target.support
    # The support's plane normal (the bars' thickness direction).
    normal = np.cross(Q1 - Q3, Q2 - Q3)
    normal /= np.linalg.norm(normal)
    for name, a, b in (("bar_right", Q1, Q2), ("bar_upper", Q3, Q1), ("bar_lower", Q3, Q2)):
        edge = (b - a) / np.linalg.norm(b - a)
        across = np.cross(edge, normal)  # [normal, across, edge] right-handed
        # Boxes long enough to overlap at the corners: collision shapes. The exact mitred
        # frame (outer corners P1, P3, P5) comes from target_corner_points.
        ext = sup.bar_width
        R = np.column_stack([normal, across, edge])
        size = np.array([sup.bar_thickness, sup.bar_width, np.linalg.norm(b - a) + ext])
        solids.append(Solid(name, SolidKind.BOX, transform(R, 0.5 * (a + b)), size, "support"))
    panel = target.panel
    root_y = panel_root_y(target)
    centre = np.array([0.0, root_y + 0.5 * panel.length, 0.5 * (Q1[2] + Q2[2])])
    solids.append(
        Solid(
            "panel",
            SolidKind.BOX,
            transform(np.eye(3), centre),
            np.array([panel.thickness, panel.length, panel.height]),
            "panel",
        )
    )
    from capturekit.core.target.features import feature_solids  # it builds on this module

    solids.extend(feature_solids(target))
    return solids


def gripper_solids(chaser: ChaserConfig) -> list[Solid]:
    """The gripper's two open fingers, in link 6's frame (``chaser.gripper``).

    Each finger is a box beside Σ_E's z axis (at ±y_E), from the palm (``palm_offset``
    behind Σ_E) ``finger_length`` along +z_E.
    """
    g = chaser.gripper
    T_link6_from_ee = ArmGeometry.from_config(chaser).T_link6_from_ee
    z_mid = -g.palm_offset + 0.5 * g.finger_length
    y_mid = g.finger_gap + 0.5 * g.finger_thickness
    size = np.array([g.finger_width, g.finger_thickness, g.finger_length])
    return [
        Solid(
            name,
            SolidKind.BOX,
            T_link6_from_ee @ transform(np.eye(3), [0.0, side * y_mid, z_mid]),
            size,
            "arm",
        )
        for name, side in (("finger_left", -1.0), ("finger_right", 1.0))
    ]


def chaser_solids(chaser: ChaserConfig) -> list[list[Solid]]:
    """Solids of each chaser body, in its body frame: [base, B1, …, B6].

    Each link is drawn as cylinders from its joint to its CM and on to the next joint,
    which follows Table I's a_i and b_i exactly; link 6's last cylinder stops at the
    gripper's palm, and the gripper's fingers are part of link 6 (``gripper_solids``).
    """
    geo = ArmGeometry.from_config(chaser)
    bodies: list[list[Solid]] = [
        [Solid("base", SolidKind.BOX, np.eye(4), np.asarray(chaser.base.size, float), "base")]
    ]
    T_link6_from_ee = geo.T_link6_from_ee
    palm = (
        T_link6_from_ee[:3, :3] @ np.array([0.0, 0.0, -chaser.gripper.palm_offset])
        + T_link6_from_ee[:3, 3]
    )
    ends = [*(T0[:3, 3] for T0 in geo.T_parent_from_joint_zero[1:]), palm]
    for link, com, end in zip(chaser.arm.links, geo.com_in_link, ends, strict=True):
        solids = []
        for k, (p0, p1) in enumerate(((np.zeros(3), com), (com, end))):
            length = float(np.linalg.norm(p1 - p0))
            if length < 1e-6:
                continue
            solids.append(
                Solid(
                    f"{link.name}_{k}",
                    SolidKind.CYLINDER,
                    _frame_along(p0, p1),
                    np.array([link.radius, link.radius, length]),
                    "arm",
                )
            )
        bodies.append(solids)
    bodies[-1].extend(gripper_solids(chaser))
    return bodies
