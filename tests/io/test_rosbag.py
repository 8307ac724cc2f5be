import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from capturekit.core.mission.tf_tree import StaticFrame
from capturekit.errors import ArtifactError
from capturekit.io.ros_messages import TYPESTORE
from capturekit.io.rosbag import (
    TOPIC_CAPTURE_POSE,
    TOPIC_TARGET_POSE,
    read_joint_states,
    read_pose_series,
    write_truth_bag,
)
from tests.io.test_parquet import random_truth


def unit_quats(q):
    q = np.asarray(q)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.sign(q[:, :1])


def test_truth_bag_round_trip(tmp_path):
    truth = random_truth(9)
    truth = type(truth)(
        **{
            **truth.__dict__,
            "time_s": np.arange(9) * 0.005,
            "r1_r2_quat_wxyz": unit_quats(truth.r1_r2_quat_wxyz),
            "r1_cap_quat_wxyz": unit_quats(truth.r1_cap_quat_wxyz),
        }
    )
    tf = {"base": ("o2", truth.base_position_xyz, unit_quats(truth.base_quat_wxyz))}
    statics = [StaticFrame("base", "r1", np.array([0.75, 0, 0]), np.array([1.0, 0, 0, 0]))]
    path = tmp_path / "truth"
    write_truth_bag(path, truth, tf, statics)
    poses = read_pose_series(path, TOPIC_TARGET_POSE)
    np.testing.assert_array_equal(poses.stamps_ns, np.arange(9) * 5_000_000)
    np.testing.assert_array_equal(poses.positions_xyz, truth.r1_r2_position_xyz)
    np.testing.assert_array_equal(poses.quats_wxyz, truth.r1_r2_quat_wxyz)
    assert poses.frame_id == "r1"
    cap = read_pose_series(path, TOPIC_CAPTURE_POSE)
    np.testing.assert_array_equal(cap.positions_xyz, truth.r1_cap_position_xyz)
    _stamps, joints = read_joint_states(path)
    np.testing.assert_array_equal(joints, truth.joint_angles_rad)
    with Reader(path) as reader:
        assert (path / "metadata.yaml").read_text().count("storage_identifier: mcap") == 1
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/tf"] == "tf2_msgs/msg/TFMessage"
        static = [
            TYPESTORE.deserialize_cdr(raw, c.msgtype)
            for c, _, raw in reader.messages()
            if c.topic == "/tf_static"
        ]
        assert static[0].transforms[0].child_frame_id == "r1"
    assert sorted(p.name for p in path.iterdir()) == ["metadata.yaml", "truth_0.mcap"]


def test_missing_bag_and_topic(tmp_path):
    with pytest.raises(ArtifactError, match="rosbag2 folder not found"):
        read_pose_series(tmp_path / "none.bag", TOPIC_TARGET_POSE)
    (tmp_path / "broken.bag").mkdir()
    with pytest.raises(ArtifactError, match="unreadable rosbag2"):
        read_pose_series(tmp_path / "broken.bag", TOPIC_TARGET_POSE)
