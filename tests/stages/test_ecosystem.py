"""The bags of a run, opened by the independent clients users open them with, as those
clients expect: ``rosbags.highlevel.AnyReader`` and ``rosbags.rosbag2.Reader`` on the
folder, the ``mcap`` library with its ROS 2 decoder on ``NAME_0.mcap``, and evo's
``evo_traj bag2`` command; stamps at the scenario's epoch."""

import datetime
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from capturekit.io.parquet import read_truth
from capturekit.io.rosbag import read_pose_series
from capturekit.stages.simulate import SimulateConfig, simulate
from tests.conftest import short

pytest.importorskip("dartpy")

EPOCH = "2026-12-14T12:00:00Z"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    sc = short(0.5, f'simulation.epoch_utc="{EPOCH}"')
    run_dir = tmp_path_factory.mktemp("eco") / "run"
    simulate(SimulateConfig(sc, run_dir, quiet=True))
    return sc, run_dir


def _epoch_ns() -> int:
    when = datetime.datetime(2026, 12, 14, 12, tzinfo=datetime.timezone.utc)
    return int(when.timestamp()) * 1_000_000_000


def test_the_bag_is_a_rosbag2_folder_named_after_it(run):
    _sc, run_dir = run
    bag = run_dir / "truth"
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "truth_0.mcap"]
    assert "- truth_0.mcap" in (bag / "metadata.yaml").read_text()


def test_anyreader_and_reader_open_the_folder(run):
    _sc, run_dir = run
    bag = run_dir / "truth"
    with AnyReader([bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert reader.start_time == _epoch_ns()
        description = next(
            reader.deserialize(raw, c.msgtype)
            for c, _t, raw in reader.messages()
            if c.topic == "/robot_description"
        )
    assert topics["/truth/capture_pose"] == "geometry_msgs/msg/PoseStamped"
    assert topics["/joint_states"] == "sensor_msgs/msg/JointState"
    assert topics["/robot_description"] == "std_msgs/msg/String"
    assert description.data == (run_dir / "chaser.urdf").read_text()
    with Reader(bag) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert qos["/robot_description"][0].durability.name == "TRANSIENT_LOCAL"


def test_stamps_are_the_epoch_plus_mission_time(run):
    sc, run_dir = run
    assert sc.simulation.epoch_ns == _epoch_ns()
    truth, meta = read_truth(run_dir / "truth.parquet")
    assert meta["epoch_utc"] == EPOCH
    poses = read_pose_series(run_dir / "truth", "/truth/target_pose")
    np.testing.assert_array_equal(
        poses.stamps_ns, _epoch_ns() + np.round(truth.time_s * 1e9).astype(np.int64)
    )
    np.testing.assert_allclose(poses.mission_time_s, truth.time_s, atol=1e-9)


def test_the_mcap_library_decodes_it(run):
    mcap_reader = pytest.importorskip("mcap.reader")
    decoder = pytest.importorskip("mcap_ros2.decoder")
    _sc, run_dir = run
    with open(run_dir / "truth" / "truth_0.mcap", "rb") as fh:
        reader = mcap_reader.make_reader(fh, decoder_factories=[decoder.DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes  # indexed
        stamps, frames = [], set()
        for _schema, channel, message, ros_msg in reader.iter_decoded_messages(
            topics=["/truth/target_pose", "/tf_static"]
        ):
            if channel.topic == "/tf_static":
                frames = {t.child_frame_id for t in ros_msg.transforms}
                continue
            stamp = ros_msg.header.stamp.sec * 1_000_000_000 + ros_msg.header.stamp.nanosec
            assert stamp == message.log_time
            stamps.append(stamp)
    assert stamps[0] == _epoch_ns()
    assert "camera_base_left_optical_frame" in frames


def test_evo_traj_bag2_reads_it(run, tmp_path):
    evo_traj = shutil.which("evo_traj") or str(Path(sys.executable).parent / "evo_traj")
    if not Path(evo_traj).exists():
        pytest.skip("evo is not installed")
    _sc, run_dir = run
    done = subprocess.run(
        [evo_traj, "bag2", str(run_dir / "truth"), "/truth/target_pose", "--save_as_tum"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    tum = np.loadtxt(tmp_path / "truth_target_pose.tum")
    truth, _ = read_truth(run_dir / "truth.parquet")
    np.testing.assert_allclose(tum[:, 0] - _epoch_ns() * 1e-9, truth.time_s, atol=1e-6)
    np.testing.assert_allclose(tum[:, 1:4], truth.r1_r2_position_xyz, atol=1e-12)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ('"2010-13-01T00:00:00Z"', "expected an ISO 8601 UTC date-time"),
        ('"2010-01-01T00:00:00+02:00"', "expected a UTC date-time"),
        ('"2010-01-01T00:00:00"', "expected a UTC date-time"),
        ('"1969-12-31T00:00:00Z"', "expected a date-time from 1970 on"),
    ],
)
def test_a_bad_epoch_names_its_set_key(value, message):
    from capturekit.errors import ScenarioError

    with pytest.raises(ScenarioError, match=f"^--set simulation.epoch_utc: {message}"):
        short(0.5, f"simulation.epoch_utc={value}")


def _resolve(msg, path):
    for name in path:
        msg = getattr(msg, name)
    return float(msg)


def test_the_foxglove_layout_names_what_the_bags_hold(tmp_path):
    """Every topic and plotted message path of docs/foxglove-layout.json is in the bags."""
    import json

    from capturekit.io.ros_messages import TYPESTORE
    from capturekit.io.rosbag import STEREO_TOPICS
    from capturekit.stages.replay import ReplayConfig, Sensing, replay

    layout = json.loads((Path(__file__).parents[2] / "docs" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    run_dir = tmp_path / "run"
    replay(
        ReplayConfig(short(1.0, "closed_loop.duration_s=6.0"), run_dir, Sensing.TRUTH, quiet=True)
    )
    first = {}
    with Reader(run_dir / "closed_loop") as reader:
        for c, _t, raw in reader.messages():
            first.setdefault(c.topic, TYPESTORE.deserialize_cdr(raw, c.msgtype))
    image_topics = {t for pair in STEREO_TOPICS.values() for t in pair}
    for key, panel in panels.items():
        if key.startswith("Image!"):
            mode = panel["imageMode"]
            assert {mode["imageTopic"], mode["calibrationTopic"]} <= image_topics, key
        elif key.startswith("3D!"):
            assert set(panel["topics"]) <= set(first), key
            urdf = {v["topic"] for v in panel["layers"].values() if v["layerId"] == "foxglove.Urdf"}
            assert urdf == {"/robot_description", "/target_description"} <= set(first)
            assert panel["followTf"] in {t.child_frame_id for t in first["/tf_static"].transforms}
        elif key.startswith("Plot!"):
            # Studio's key for a panel's title (a "title" key is ignored: the header says "Plot")
            assert panel["foxglovePanelTitle"] and "title" not in panel, key
            for entry in panel["paths"]:
                topic, *fields = entry["value"].split(".")
                value = _resolve(first[topic], fields)  # an AttributeError names a bad path
                assert np.isfinite(value), entry["value"]
        else:
            raise AssertionError(f"unexpected panel {key}")
    assert sorted(_leaves(layout["layout"])) == sorted(panels)


def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])
