"""The URDF robot descriptions, loaded by an independent library (yourdfpy), against the
skeletons DART builds from the same scenario: masses, inertias, CM offsets and the forward
kinematics at random joint angles."""

import numpy as np
import pytest

from capturekit.errors import ArtifactError
from capturekit.io.urdf import LINK_NAMES, chaser_urdf, read_urdf, target_urdf, write_urdf

yourdfpy = pytest.importorskip("yourdfpy")
pytest.importorskip("dartpy")

from capturekit.sim.models import build_chaser, build_target  # noqa: E402


def _load(tmp_path, name, text):
    path = tmp_path / f"{name}.urdf"
    write_urdf(path, text)
    assert read_urdf(path) == text
    return yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)


def _dart_inertia(body):
    inertia = body.getInertia()
    return inertia.getMass(), np.asarray(body.getLocalCOM()), np.asarray(inertia.getMoment())


def _urdf_inertia(robot, link):
    inertial = robot.link_map[link].inertial
    return inertial.mass, inertial.origin[:3, 3], np.asarray(inertial.inertia)


def test_chaser_urdf_equals_dart(tmp_path, paper):
    robot = _load(tmp_path, "chaser", chaser_urdf(paper))
    assert robot.base_link == "base"
    assert robot.actuated_joint_names == [f"joint{i}" for i in range(1, 7)]
    skel, _arm = build_chaser(paper)
    names = ["base", *LINK_NAMES]
    for i, name in enumerate(names):
        m_d, com_d, I_d = _dart_inertia(skel.getBodyNode(i))
        m_u, com_u, I_u = _urdf_inertia(robot, name)
        assert m_u == m_d, name
        np.testing.assert_array_equal(com_u, com_d, err_msg=name)
        np.testing.assert_array_equal(I_u, I_d, err_msg=name)
    # Table I's link masses, for a reader who does not trust the comparison above.
    assert [robot.link_map[n].inertial.mass for n in LINK_NAMES] == [
        link.mass for link in paper.chaser.arm.links
    ]
    rng = np.random.default_rng(16)
    lim = paper.capture.arm
    for _ in range(5):
        q = np.radians(rng.uniform(lim.joint_min_deg, lim.joint_max_deg))
        # DART: the base's free joint at the identity, so world = base frame.
        skel.setPositions(np.concatenate([np.zeros(6), q]))
        robot.update_cfg(q)
        for i, name in enumerate(LINK_NAMES, start=1):
            T_dart = np.asarray(skel.getBodyNode(i).getWorldTransform().matrix())
            T_urdf = robot.get_transform(name, "base")
            np.testing.assert_allclose(T_urdf, T_dart, atol=1e-12, err_msg=name)
    # The frames without a body are those of /tf_static.
    from capturekit.core.mission.tf_tree import tf_tree
    from tests.io.test_parquet import random_truth

    _dyn, statics = tf_tree(paper, random_truth(2))
    for s in statics:
        if s.child in robot.link_map:
            T = robot.get_transform(s.child, s.parent)
            np.testing.assert_allclose(T[:3, 3], s.position_xyz, atol=1e-12, err_msg=s.child)


def test_target_urdf_equals_dart(tmp_path, paper):
    robot = _load(tmp_path, "target", target_urdf(paper))
    body = build_target(paper).getBodyNode(0)
    m_d, com_d, I_d = _dart_inertia(body)
    m_u, com_u, I_u = _urdf_inertia(robot, "target")
    assert m_u == m_d == paper.target.mass
    np.testing.assert_array_equal(com_u, com_d)
    np.testing.assert_array_equal(I_u, I_d)
    # Every DART shape is a visual and a collision of the URDF, at the same pose.
    visuals = {v.name: v for v in robot.link_map["target"].visuals}
    for k in range(body.getNumShapeNodes()):
        node = body.getShapeNode(k)
        T_dart = np.asarray(node.getRelativeTransform().matrix())
        np.testing.assert_allclose(visuals[node.getName()].origin, T_dart, atol=1e-12)
    assert {"r2", "cap"} <= set(robot.link_map)


def test_read_urdf_refuses_other_files(tmp_path):
    (tmp_path / "x.urdf").write_text("<notarobot/>")
    with pytest.raises(ArtifactError, match="expected a <robot>"):
        read_urdf(tmp_path / "x.urdf")
    with pytest.raises(ArtifactError, match="not readable"):
        read_urdf(tmp_path / "none.urdf")
