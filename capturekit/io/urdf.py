"""URDF robot descriptions of the chaser and the target, from the model DART builds.

``sim.models`` builds the DART skeletons from the scenario through ``core``: the joint
placements of ``ArmGeometry``, Table I's masses, CM offsets and inertias, and the solids of
``core.spatial.geometry``. This module writes the same inputs as URDF, so Pinocchio,
MuJoCo, RViz or Foxglove load the robots that were simulated. Link names are the TF frame
names of the bags (``base``, ``link1`` … ``link6``, ``target``), so a 3D panel draws the
robots on ``/tf``; the frames without a body (``r1``, ``ee``, the camera optical frames,
``r2``, ``cap``) are massless links on fixed joints, at the poses of ``/tf_static``.
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.camera.pinhole import T_parent_from_camera
from capturekit.core.config.scenario import MountFrame, Scenario
from capturekit.core.mission.tf_tree import camera_frame_id
from capturekit.core.spatial.frames import FloatArray
from capturekit.core.spatial.geometry import (
    MATERIAL_RGB,
    Solid,
    SolidKind,
    chaser_solids,
    target_solids,
    target_support_frames,
)
from capturekit.io.atomic import atomic_write_bytes

CHASER_ROBOT = "chaser"
TARGET_ROBOT = "target"
JOINT_NAMES = tuple(f"joint{i}" for i in range(1, 7))
LINK_NAMES = tuple(f"link{i}" for i in range(1, 7))


def _num(x: float) -> str:
    return repr(float(x))  # shortest exact round trip: the loaders get DART's doubles


def _vec(v: FloatArray | tuple[float, ...]) -> str:
    return " ".join(_num(x) for x in np.asarray(v, float).reshape(-1))


def _origin(parent: ET.Element, T: FloatArray) -> None:
    with warnings.catch_warnings():
        # At gimbal lock scipy sets the third angle to 0; the angles still give the matrix.
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(np.asarray(T, float)[:3, :3]).as_euler("xyz")  # fixed X-Y-Z
    ET.SubElement(parent, "origin", xyz=_vec(np.asarray(T)[:3, 3]), rpy=_vec(rpy))


def _inertial(
    link: ET.Element,
    mass: float,
    com_xyz: FloatArray,
    moments: tuple[float, ...],
    products: tuple[float, ...],
) -> None:
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_vec(com_xyz), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=_num(mass))
    (ixx, iyy, izz), (ixy, ixz, iyz) = moments, products
    ET.SubElement(
        inertial,
        "inertia",
        ixx=_num(ixx),
        ixy=_num(ixy),
        ixz=_num(ixz),
        iyy=_num(iyy),
        iyz=_num(iyz),
        izz=_num(izz),
    )


def _geometry(parent: ET.Element, solid: Solid) -> None:
    geometry = ET.SubElement(parent, "geometry")
    if solid.kind is SolidKind.BOX:
        ET.SubElement(geometry, "box", size=_vec(solid.size))
    else:  # a cylinder along its z axis: size = (radius, radius, height), as DART's
        ET.SubElement(geometry, "cylinder", radius=_num(solid.size[0]), length=_num(solid.size[2]))


def _solids(link: ET.Element, solids: list[Solid]) -> None:
    for solid in solids:
        visual = ET.SubElement(link, "visual", name=solid.name)
        _origin(visual, solid.T_body_from_solid)
        _geometry(visual, solid)
        ET.SubElement(visual, "material", name=solid.material)
        collision = ET.SubElement(link, "collision", name=solid.name)
        _origin(collision, solid.T_body_from_solid)
        _geometry(collision, solid)


def _materials(robot: ET.Element, names: set[str]) -> None:
    for name in sorted(names):
        material = ET.SubElement(robot, "material", name=name)
        ET.SubElement(material, "color", rgba=f"{_vec(MATERIAL_RGB[name])} 1.0")


def _fixed(robot: ET.Element, parent: str, child: str, T: FloatArray) -> None:
    ET.SubElement(robot, "link", name=child)
    joint = ET.SubElement(robot, "joint", name=f"{parent}_to_{child}", type="fixed")
    _origin(joint, T)
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)


def _text(robot: ET.Element) -> str:
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def chaser_urdf(scenario: Scenario) -> str:
    """URDF of the chaser: the free base (root link ``base``, frame at its CM), the six
    revolute joints of Table I with their links' masses, CM offsets and inertias, the
    gripper's fingers on ``link6``, and ``r1``, ``ee`` and the cameras as frames."""
    cfg = scenario.chaser
    arm = ArmGeometry.from_config(cfg)
    solids = chaser_solids(cfg)
    limits = scenario.capture.arm
    robot = ET.Element("robot", name=CHASER_ROBOT)
    _materials(robot, {s.material for body in solids for s in body})
    base = ET.SubElement(robot, "link", name="base")
    _inertial(base, cfg.base.mass, np.zeros(3), cfg.base.moments, cfg.base.products)
    _solids(base, solids[0])
    parent = "base"
    for i, link_cfg in enumerate(cfg.arm.links):
        link = ET.SubElement(robot, "link", name=LINK_NAMES[i])
        _inertial(link, link_cfg.mass, arm.com_in_link[i], link_cfg.moments, link_cfg.products)
        _solids(link, solids[i + 1])
        joint = ET.SubElement(robot, "joint", name=JOINT_NAMES[i], type="revolute")
        _origin(joint, arm.T_parent_from_joint_zero[i])
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=LINK_NAMES[i])
        ET.SubElement(joint, "axis", xyz="0 0 1")
        ET.SubElement(
            joint,
            "limit",
            lower=_num(np.radians(limits.joint_min_deg[i])),
            upper=_num(np.radians(limits.joint_max_deg[i])),
            effort=_num(1e3),
            velocity=_num(np.radians(limits.max_rate_deg_s[i])),
        )
        parent = LINK_NAMES[i]
    _fixed(robot, "base", "r1", arm.T_base_from_r1)
    _fixed(robot, "link6", "ee", arm.T_link6_from_ee)
    for name in ("base_left", "base_right", "ee_left", "ee_right"):
        mount = getattr(scenario.cameras, name)
        mount_frame = "r1" if mount.parent is MountFrame.R1 else "ee"
        _fixed(robot, mount_frame, camera_frame_id(name), T_parent_from_camera(mount))
    return _text(robot)


def target_urdf(scenario: Scenario) -> str:
    """URDF of the target: one rigid body (root link ``target``, frame at its CM) with the
    bus, the panel and its support, and the frames ``r2`` and ``cap``."""
    cfg = scenario.target
    solids = target_solids(cfg)
    robot = ET.Element("robot", name=TARGET_ROBOT)
    _materials(robot, {s.material for s in solids})
    body = ET.SubElement(robot, "link", name="target")
    _inertial(body, cfg.mass, np.zeros(3), cfg.moments, cfg.products)
    _solids(body, solids)
    frames = target_support_frames(cfg)
    _fixed(robot, "target", "r2", frames.T_points_from_r2)
    _fixed(robot, "target", "cap", frames.T_points_from_cap)
    return _text(robot)


def robot_descriptions(scenario: Scenario) -> dict[str, str]:
    """The bags' latched description topics: ``/robot_description`` (the chaser, the ROS
    convention's robot) and ``/target_description``."""
    return {
        "/robot_description": chaser_urdf(scenario),
        "/target_description": target_urdf(scenario),
    }


def write_urdf(path: Path, text: str) -> None:
    """Write a URDF document atomically."""
    atomic_write_bytes(path, text.encode())


def read_urdf(path: Path) -> str:
    """A URDF document's text; ArtifactError if it is missing or not XML with a robot."""
    from capturekit.errors import ArtifactError

    try:
        text = path.read_text()
    except OSError as exc:
        raise ArtifactError(f"{path}: not readable ({exc.strerror or exc})") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ArtifactError(f"{path}: not XML ({exc})") from None
    if root.tag != "robot":
        raise ArtifactError(f"{path}: expected a <robot> URDF document, found <{root.tag}>")
    return text


__all__ = [
    "CHASER_ROBOT",
    "JOINT_NAMES",
    "LINK_NAMES",
    "TARGET_ROBOT",
    "chaser_urdf",
    "read_urdf",
    "robot_descriptions",
    "target_urdf",
    "write_urdf",
]
