"""The TF tree composes to the scene's poses: every camera and link where scene_state has it."""

import numpy as np

from capturekit.core.mission.scene import CAMERA_NAMES, scene_state
from capturekit.core.mission.tf_tree import camera_frame_id, tf_tree
from capturekit.core.spatial.frames import rotation_from_quat_wxyz, transform
from capturekit.io.scenario_file import load_scenario
from tests.io.test_parquet import random_truth


def _T(p, q):
    return transform(rotation_from_quat_wxyz(q).as_matrix(), p)


def test_tree_composes_to_the_scene_state():
    sc = load_scenario()
    truth = random_truth(3, seed=4)
    # Unit quaternions: the tree passes base and target poses through unchanged.
    for name in ("base_quat_wxyz", "target_quat_wxyz"):
        q = getattr(truth, name)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    dynamic, statics = tf_tree(sc, truth)
    static = {s.child: (s.parent, _T(s.position_xyz, s.quat_wxyz)) for s in statics}
    for row in range(3):
        poses = {"o2": np.eye(4)}

        def pose_of(child, row=row, poses=poses):
            if child not in poses:
                if child in dynamic:
                    parent, p, q = dynamic[child]
                    T = _T(p[row], q[row])
                else:
                    parent, T = static[child]
                poses[child] = pose_of(parent) @ T
            return poses[child]

        state = scene_state(
            sc,
            truth.base_position_xyz[row],
            truth.base_quat_wxyz[row],
            truth.joint_angles_rad[row],
            truth.target_position_xyz[row],
            truth.target_quat_wxyz[row],
        )
        for body, T in state.bodies.items():
            np.testing.assert_allclose(pose_of(body), T, atol=1e-9, err_msg=body)
        for cam in CAMERA_NAMES:
            frame = camera_frame_id(cam)  # camera_base_left_optical_frame …
            np.testing.assert_allclose(pose_of(frame), state.cameras[cam], atol=1e-9)
    assert {s.child for s in statics} >= {"r1", "ee", "r2", "cap"}
