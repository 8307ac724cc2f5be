"""The scene at one instant: the same poses whether its constant parts are cached or not."""

from dataclasses import replace

import numpy as np

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.camera.pinhole import T_parent_from_camera
from capturekit.core.config.scenario import MountFrame
from capturekit.core.mission.scene import CAMERA_NAMES, scene_state
from capturekit.core.spatial.frames import rotation_from_quat_wxyz, transform


def _uncached(sc, p, q, theta, pt, qt):
    """``scene_state`` as it was before its arm geometry and mounts were cached."""
    arm = ArmGeometry.from_config(sc.chaser)
    T_base = transform(rotation_from_quat_wxyz(q).as_matrix(), p)
    links = arm.link_transforms(theta)
    T_r1 = T_base @ arm.T_base_from_r1
    T_ee = T_base @ links[-1] @ arm.T_link6_from_ee
    bodies = {"target": transform(rotation_from_quat_wxyz(qt).as_matrix(), pt), "base": T_base}
    bodies.update({f"link{i + 1}": T_base @ T for i, T in enumerate(links)})
    cameras = {}
    for name in CAMERA_NAMES:
        mount = getattr(sc.cameras, name)
        parent = T_r1 if mount.parent is MountFrame.R1 else T_ee
        cameras[name] = parent @ T_parent_from_camera(mount)
    return bodies, cameras


def test_cached_scene_is_the_computed_one_bit_for_bit_and_follows_the_config(paper):
    rng = np.random.default_rng(4)
    other = replace(
        paper,
        chaser=replace(paper.chaser, base=replace(paper.chaser.base, r1_offset=(0.8, 0.1, -0.05))),
    )
    for sc in (paper, other, paper):
        for _ in range(5):
            q = rng.normal(size=4)
            qt = rng.normal(size=4)
            args = (rng.normal(size=3), q / np.linalg.norm(q), rng.uniform(-3, 3, 6))
            args += (rng.normal(size=3), qt / np.linalg.norm(qt))
            got = scene_state(sc, *args)
            bodies, cameras = _uncached(sc, *args)
            assert got.bodies.keys() == bodies.keys() and got.cameras.keys() == cameras.keys()
            for k, T in bodies.items():
                np.testing.assert_array_equal(got.bodies[k], T)
            for k, T in cameras.items():
                np.testing.assert_array_equal(got.cameras[k], T)
                assert got.cameras[k].flags.writeable  # the caller's own array
