"""The simulate stage on the paper's scenario, end to end."""

import json

import numpy as np
import pytest

from capturekit.core.spatial.frames import euler_zyx_deg, rotation_from_quat_wxyz
from capturekit.io.manifest import sha256_file
from capturekit.io.parquet import read_truth
from capturekit.io.rosbag import TOPIC_CAPTURE_POSE, TOPIC_TARGET_POSE, read_pose_series
from capturekit.stages.simulate import SimulateConfig, simulate
from tests.conftest import short
from tests.core.target.test_support import EQ32, EQ33

pytest.importorskip("dartpy")


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory, paper):
    return simulate(SimulateConfig(paper, tmp_path_factory.mktemp("paper") / "run", quiet=True))


@pytest.mark.parametrize(("topic", "eq"), [(TOPIC_TARGET_POSE, EQ32), (TOPIC_CAPTURE_POSE, EQ33)])
def test_initial_truth_from_bag_matches_eqs_32_33(paper_run, paper, topic, eq):
    poses = read_pose_series(paper_run.bag_path, topic)
    assert poses.stamps_ns[0] == paper.simulation.epoch_ns and poses.frame_id == "r1"
    assert poses.mission_time_s[0] == 0.0
    assert np.abs(poses.positions_xyz[0] - eq[0]).max() < 1e-3
    psi = euler_zyx_deg(rotation_from_quat_wxyz(poses.quats_wxyz[0]))
    assert np.abs(psi - eq[1]).max() < 0.05


def test_ground_truth_approach_reaches_desired_pose(paper_run, paper):
    truth = paper_run.truth
    err_p = np.linalg.norm(truth.r1_r2_position_xyz[-1] - paper.approach.desired_position)
    att = rotation_from_quat_wxyz(truth.r1_r2_quat_wxyz[-1]).magnitude()
    assert err_p < paper.capture.position_threshold / 5
    assert np.degrees(att) < paper.capture.attitude_threshold_deg / 5
    # The arm stayed at Θ0 throughout the approach.
    theta0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    wrapped = np.angle(np.exp(1j * (truth.joint_angles_rad - theta0)))
    assert np.abs(wrapped).max() < np.radians(0.5)
    # One row per 200 Hz control step.
    np.testing.assert_allclose(np.diff(truth.time_s), 1 / 200, atol=1e-12)


def test_artifacts_and_manifest(paper_run, paper):
    run = paper_run.run_dir
    names = sorted(p.name for p in run.iterdir())
    assert names == [
        "chaser.urdf",
        "manifest.json",
        "scenario.toml",
        "target.urdf",
        "truth",
        "truth.parquet",
    ]
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["scenario_sha256"] == paper.digest()
    assert manifest["seed"] == paper.seed
    arts = manifest["stages"]["simulate"]["artifacts"]
    assert arts["truth.parquet"]["sha256"] == sha256_file(run / "truth.parquet")
    assert "truth/truth_0.mcap" in arts and "chaser.urdf" in arts
    truth, meta = read_truth(run / "truth.parquet")
    assert meta["scenario_sha256"] == paper.digest()
    np.testing.assert_array_equal(truth.r1_r2_position_xyz, paper_run.truth.r1_r2_position_xyz)


def test_same_scenario_same_numbers(tmp_path):
    sc = short(0.5)
    a = simulate(SimulateConfig(sc, tmp_path / "a", quiet=True))
    b = simulate(SimulateConfig(sc, tmp_path / "b", quiet=True))
    ta, _ = read_truth(a.truth_path)
    tb, _ = read_truth(b.truth_path)
    for name, col in ta.to_columns().items():
        np.testing.assert_array_equal(col, tb.to_columns()[name], err_msg=name)
    assert sha256_file(a.truth_path) == sha256_file(b.truth_path)
