"""Contact reports and clearance from DART's collision checking."""

import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.arm.clearance import ClearanceModel
from capturekit.core.spatial.frames import invert_transform, transform

dart = pytest.importorskip("dartpy")

from capturekit.sim.contacts import ContactMonitor  # noqa: E402
from capturekit.sim.models import build_models, free_joint_positions  # noqa: E402


def place(models, T_o2_from_base, theta, T_o2_from_target=None):
    models.chaser.setPositions(np.concatenate([free_joint_positions(T_o2_from_base), theta]))
    models.target.setPositions(
        free_joint_positions(np.eye(4) if T_o2_from_target is None else T_o2_from_target)
    )


@pytest.fixture()
def models(paper):
    return build_models(paper)


def test_clearance_is_the_gap_between_base_and_bus(paper, models):
    theta0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    mon = ContactMonitor(models)
    for gap in (0.5, 0.1, 0.01):
        # Base box (1.5 m) face to face with the bus (1 m), offset sideways within the face.
        place(models, transform(np.eye(3), [-(0.75 + 0.5 + gap), 0.2, -0.1]), theta0)
        s = mon.query_clearance(0.0)
        assert s.distance_m == pytest.approx(gap, abs=1e-9)
        assert (s.chaser_shape, s.target_shape) == ("base", "bus")
    assert mon.min_clearance_m == pytest.approx(0.01, abs=1e-9)
    assert mon.min_clearance_by_target_shape["bus"] == pytest.approx(0.01, abs=1e-9)


def test_contact_is_reported_with_bodies_and_depth(paper, models):
    theta0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    place(models, transform(np.eye(3), [-1.26, 0.2, 0.1]), theta0)
    dq = np.zeros(12)
    dq[3] = 0.5  # into the bus
    models.chaser.setVelocities(dq)
    models.target.setVelocities(np.zeros(6))
    mon = ContactMonitor(models)
    dt = models.world.getTimeStep()
    for k in range(100):
        models.world.step()
        mon.after_step((k + 1) * dt)
    assert len(mon.contacts) == 1  # one episode, however many steps it lasted
    c = mon.contacts[0]
    assert (c.body_a, c.body_b, c.shape_a, c.shape_b) == ("base", "target", "base", "bus")
    assert 0.0 < c.depth_m < 0.02
    assert c.point_xyz[0] == pytest.approx(-0.5, abs=0.01)  # on the bus's −x face
    d = mon.summary()["collisions"][0]
    assert d["body_a"] == "base" and d["depth_m"] == c.depth_m


def test_ignored_pair_is_not_reported(paper, models):
    theta0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    place(models, transform(np.eye(3), [-1.24, 0.2, 0.1]), theta0)  # overlapping by 1 cm
    mon = ContactMonitor(models)
    mon.ignore("base")
    models.world.step()
    mon.after_step(0.005)
    assert mon.contacts == []
    models2 = build_models(paper)
    place(models2, transform(np.eye(3), [-1.24, 0.2, 0.1]), theta0)
    mon2 = ContactMonitor(models2)
    models2.world.step()
    mon2.after_step(0.005)
    assert [c.body_a for c in mon2.contacts] == ["base"]


def test_every_solid_is_a_proper_rotation(models):
    """FCL assumes proper rotations: a mirrored shape frame gives wrong distances."""
    for skel in (models.chaser, models.target):
        for body in skel.getBodyNodes():
            for i in range(body.getNumShapeNodes()):
                R = body.getShapeNode(i).getRelativeTransform().rotation()
                assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_planning_model_agrees_with_fcl(paper, models):
    """The planner's sphere model of the arm against DART's FCL distances, arm near the
    target: within the model's documented approximation (capsules for cylinders)."""
    model = ClearanceModel(paper)
    mon = ContactMonitor(models)
    rng = np.random.default_rng(3)
    base_link = {"base"}
    compared = 0
    T_o2_from_base = transform(np.eye(3), [-2.35, 0.75, 0.0])
    q_grasp = np.radians([3.0, -167.0, 79.0, -3.0, -88.0, 132.0])
    for _ in range(40):
        q = q_grasp + rng.normal(size=6) * np.radians(6.0)
        T_o2_from_target = transform(
            Rotation.from_rotvec(rng.normal(size=3) * 0.05).as_matrix(), np.zeros(3)
        )
        place(models, T_o2_from_base, q, T_o2_from_target)
        fcl = min(
            float(p.group.distance(mon._option, mon._result))
            for p in mon._pairs
            if p.chaser_body not in base_link
        )
        c = model.clearance(q, invert_transform(T_o2_from_base) @ T_o2_from_target)[0]
        if fcl <= 0.0 or c.target_m <= 0.0:
            continue  # in contact: FCL's distance is 0
        compared += 1
        # Capsules stand in for cylinders: at a cylinder's rim the model is up to
        # r(1 − 1/√2) ≈ 15 mm optimistic, elsewhere exact to the 1 cm sampling (≤ 1 mm).
        assert -1.5e-3 <= c.target_m - fcl <= 0.016
    assert compared >= 20


def test_distance_query_cost(paper, models):
    theta0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    place(models, transform(np.eye(3), [-2.35, 0.75, 0.0]), theta0)
    mon = ContactMonitor(models)
    mon.query_clearance(0.0)
    t0 = time.perf_counter()
    for _ in range(50):
        mon.query_clearance(0.0)
    per_query_ms = (time.perf_counter() - t0) / 50 * 1e3
    print(f"clearance query: {len(mon._pairs)} pairs, {per_query_ms:.3f} ms")
    assert per_query_ms < 5.0  # ~0.1–0.3 ms on the development machine
