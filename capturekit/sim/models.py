"""DART skeletons of the chaser (free-floating base + 6 revolute joints) and the target."""

from __future__ import annotations

from dataclasses import dataclass

import dartpy as dart
import numpy as np

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.config.scenario import Scenario
from capturekit.core.spatial.frames import FloatArray
from capturekit.core.spatial.geometry import (
    MATERIAL_RGB,
    Solid,
    SolidKind,
    chaser_solids,
    target_solids,
)

COLOURS = MATERIAL_RGB


@dataclass
class Models:
    """The DART world and handles to the bodies the stages read."""

    world: dart.simulation.World
    chaser: dart.dynamics.Skeleton
    target: dart.dynamics.Skeleton
    base: dart.dynamics.BodyNode
    links: list[dart.dynamics.BodyNode]
    target_body: dart.dynamics.BodyNode
    arm: ArmGeometry


def _isometry(T: FloatArray) -> dart.math.Isometry3:
    iso = dart.math.Isometry3()
    iso.set_rotation(np.asarray(T[:3, :3], dtype=float))
    iso.set_translation(np.asarray(T[:3, 3], dtype=float))
    return iso


def _add_solids(body: dart.dynamics.BodyNode, solids: list[Solid]) -> None:
    for solid in solids:
        if solid.kind is SolidKind.BOX:
            shape = dart.dynamics.BoxShape(np.asarray(solid.size, dtype=float))
        else:
            shape = dart.dynamics.CylinderShape(float(solid.size[0]), float(solid.size[2]))
        node = body.createShapeNode(shape)
        node.setName(solid.name)  # contact reports name the shapes
        node.setRelativeTransform(_isometry(solid.T_body_from_solid))
        node.createVisualAspect().setColor(np.array(COLOURS[solid.material]))
        node.createCollisionAspect()
        node.createDynamicsAspect()  # friction and restitution for contacts


def _set_inertia(
    body: dart.dynamics.BodyNode,
    mass: float,
    com: FloatArray,
    moments: tuple[float, ...],
    products: tuple[float, ...],
) -> None:
    body.setMass(float(mass))
    body.setLocalCOM(np.asarray(com, dtype=float))
    ixx, iyy, izz = moments
    ixy, ixz, iyz = products
    body.setMomentOfInertia(ixx, iyy, izz, ixy, ixz, iyz)


def build_chaser(scenario: Scenario) -> tuple[dart.dynamics.Skeleton, ArmGeometry]:
    """Free-floating base (body frame at its CM) and the arm of Table I.

    Link i's body frame is joint i's frame: its origin on the joint axis, z along it.
    """
    cfg = scenario.chaser
    arm = ArmGeometry.from_config(cfg)
    solids = chaser_solids(cfg)
    skel = dart.dynamics.Skeleton("chaser")
    _joint, base = skel.createFreeJointAndBodyNodePair()
    base.setName("base")
    _set_inertia(base, cfg.base.mass, np.zeros(3), cfg.base.moments, cfg.base.products)
    _add_solids(base, solids[0])
    parent = base
    for i, link in enumerate(cfg.arm.links):
        props = dart.dynamics.RevoluteJointProperties()
        props.mName = f"joint{i + 1}"
        props.mT_ParentBodyToJoint = _isometry(arm.T_parent_from_joint_zero[i])
        props.mAxis = np.array([0.0, 0.0, 1.0])
        _j, body = skel.createRevoluteJointAndBodyNodePair(parent, props)
        body.setName(link.name)
        _set_inertia(body, link.mass, np.asarray(link.a, float), link.moments, link.products)
        _add_solids(body, solids[i + 1])
        parent = body
    skel.disableSelfCollisionCheck()
    return skel, arm


def build_target(scenario: Scenario) -> dart.dynamics.Skeleton:
    """The target: one rigid body, origin at its CM (the cube's centre)."""
    cfg = scenario.target
    skel = dart.dynamics.Skeleton("target")
    _joint, body = skel.createFreeJointAndBodyNodePair()
    body.setName("target")
    _set_inertia(body, cfg.mass, np.zeros(3), cfg.moments, cfg.products)
    _add_solids(body, target_solids(cfg))
    return skel


def build_models(scenario: Scenario) -> Models:
    """Both skeletons in a zero-gravity world stepping at the physics rate."""
    world = dart.simulation.World()
    world.setGravity(np.zeros(3))
    sim = scenario.simulation
    world.setTimeStep(1.0 / (sim.control_rate_hz * sim.physics_substeps))
    chaser, arm = build_chaser(scenario)
    target = build_target(scenario)
    world.addSkeleton(chaser)
    world.addSkeleton(target)
    links = [chaser.getBodyNode(i + 1) for i in range(6)]
    return Models(world, chaser, target, chaser.getBodyNode(0), links, target.getBodyNode(0), arm)


def free_joint_positions(T_world_from_body: FloatArray) -> FloatArray:
    """DART FreeJoint positions (rotation vector, translation) of a pose."""
    return np.asarray(dart.dynamics.FreeJoint.convertToPositions(_isometry(T_world_from_body)))
