"""``capturekit import``: a user's stereo recording with its own topic names, in ROS 1 and
ROS 2 formats, written here from a rendered run, imported, then measured and benchmarked.
The measurements equal those of the run the images came from."""

import json

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from capturekit.errors import ArtifactError
from capturekit.io.parquet import read_table
from capturekit.io.recording import Recording, StereoTopics
from capturekit.io.rosbag import read_stereo_frames
from capturekit.stages.bench_vision import BenchVisionConfig, bench_vision
from capturekit.stages.import_recording import ImportConfig, import_recording
from capturekit.stages.measure import MeasureConfig, measure

ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
START_NS = 1_700_000_000_123_000_000  # the lab's clock: 2023-11-14
TOPICS = StereoTopics(
    "/lab/cam0/image_raw", "/lab/cam1/image_raw", "/lab/cam0/info", "/lab/cam1/info", "/mocap/r2"
)


def _messages(store, sc, run_dir):
    """(topic, msgtype, ns, message) of a lab recording made of the run's images: rgb8
    images (the right ones 0.2 ms late), CameraInfo and the motion-capture truth."""
    T = store.types
    frames, _ = read_table(run_dir / "frames.parquet", "capturekit.frames/1")
    cal = json.loads((run_dir / "calibration.json").read_text())
    ros1 = store is ROS1

    def header(ns, frame_id):
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if ros1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    w, h = sc.cameras.width_px, sc.cameras.height_px

    def info(ns, side, P):
        K = np.asarray(cal["intrinsics"][side]["K"], float).reshape(-1)
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        fields = dict(
            header=header(ns, f"cam_{side}"), height=h, width=w,
            distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi,
        )  # fmt: skip
        arrays = dict(d=np.zeros(5), k=K, r=np.eye(3).reshape(-1), p=P.reshape(-1))
        if ros1:
            arrays = {k.upper(): v for k, v in arrays.items()}
        return T["sensor_msgs/msg/CameraInfo"](**fields, **arrays)

    K_l = np.asarray(cal["intrinsics"]["left"]["K"], float)
    K_r = np.asarray(cal["intrinsics"]["right"]["K"], float)
    baseline = cal["extrinsics"]["baseline_m"]
    P_l = np.hstack([K_l, np.zeros((3, 1))])
    P_r = np.hstack([K_r, [[-K_r[0, 0] * baseline], [0.0], [0.0]]])
    out = []
    for fr in read_stereo_frames(run_dir / "images"):
        ns = START_NS + fr.stamp_ns
        for topic, img, skew in ((TOPICS.left, fr.left, 0), (TOPICS.right, fr.right, 200_000)):
            rgb = np.repeat(img[:, :, None], 3, axis=2).reshape(-1)
            msg = T["sensor_msgs/msg/Image"](
                header=header(ns + skew, "cam"), height=h, width=w, encoding="rgb8",
                is_bigendian=0, step=w * 3, data=rgb,
            )  # fmt: skip
            out.append((topic, "sensor_msgs/msg/Image", ns + skew, msg))
        out.append((TOPICS.left_info, "sensor_msgs/msg/CameraInfo", ns, info(ns, "left", P_l)))
        out.append((TOPICS.right_info, "sensor_msgs/msg/CameraInfo", ns, info(ns, "right", P_r)))
    for i in range(frames["frame"].size):
        ns = START_NS + int(frames["stamp_ns"][i])
        p = [float(frames[f"r1_r2_position_{c}"][i]) for c in "xyz"]
        q = [float(frames[f"r1_r2_quat_{c}"][i]) for c in "wxyz"]
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]),
        )
        msg = T["geometry_msgs/msg/PoseStamped"](header=header(ns, "r1"), pose=pose)
        out.append((TOPICS.truth_pose, "geometry_msgs/msg/PoseStamped", ns, msg))
    return sorted(out, key=lambda m: m[2])


def _write_ros2(path, sc, run_dir):
    msgs = _messages(ROS2, sc, run_dir)
    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for topic, msgtype, ns, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ROS2)
            w.write(conns[topic], ns, ROS2.serialize_cdr(msg, msgtype))


def _write_ros1(path, sc, run_dir):
    msgs = _messages(ROS1, sc, run_dir)
    with Writer1(path) as w:
        conns = {}
        for topic, msgtype, ns, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ROS1)
            w.write(conns[topic], ns, ROS1.serialize_ros1(msg, msgtype))


@pytest.fixture(scope="module")
def measured(run):
    sc, run_dir = run
    measure(MeasureConfig(sc, run_dir, "subpixel", quiet=True))
    cols, _ = read_table(run_dir / "measurements.parquet", "capturekit.measurements/1")
    return sc, run_dir, cols


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_a_foreign_recording_is_imported_measured_and_benchmarked(measured, tmp_path, fmt):
    sc, src, expected = measured
    recording = tmp_path / ("lab.bag" if fmt == "ros1" else "lab_ros2")
    (_write_ros1 if fmt == "ros1" else _write_ros2)(recording, sc, src)
    out = tmp_path / "imported"
    result = import_recording(ImportConfig(sc, out, recording, TOPICS, max_skew_ms=0.5))
    assert result.pairs == expected["frame"].size == 9 and result.with_truth
    assert result.epoch_utc == "2023-11-14T22:13:20.123000000Z"
    frames, meta = read_table(out / "frames.parquet", "capturekit.frames/1")
    src_frames, _ = read_table(src / "frames.parquet", "capturekit.frames/1")
    np.testing.assert_array_equal(frames["stamp_ns"], src_frames["stamp_ns"])
    for c in "xyz":
        np.testing.assert_allclose(
            frames[f"r1_r2_position_{c}"], src_frames[f"r1_r2_position_{c}"], atol=1e-12
        )
        np.testing.assert_allclose(
            frames[f"r1_cap_position_{c}"], src_frames[f"r1_cap_position_{c}"], atol=1e-9
        )
    assert meta["epoch_utc"] == result.epoch_utc
    measure(MeasureConfig(sc, out, "subpixel", quiet=True))
    got, _ = read_table(out / "measurements.parquet", "capturekit.measurements/1")
    np.testing.assert_array_equal(got["status"], expected["status"])
    ok = expected["status"] == "ok"
    assert ok.sum() >= 7
    for c in "xyz":
        # camera_info carries K and the baseline but not the calibrated rotation of the pair:
        # the poses agree to the calibration's small residual, not to the bit.
        np.testing.assert_allclose(
            got[f"r1_r2_position_{c}"][ok], expected[f"r1_r2_position_{c}"][ok], atol=5e-3
        )
    bench = bench_vision(BenchVisionConfig(sc, out, ("subpixel",), quiet=True))
    assert bench is not None
    text = (out / "bench" / "vision.csv").read_text()
    assert "subpixel" in text
    if fmt == "ros2":  # the report too, once (it renders its snapshots)
        from capturekit.stages.report import ReportConfig, report

        page = report(ReportConfig(out, quiet=True))
        md = (page.out_dir / "report.md").read_text()
        assert "measurement_errors.png" in md and (page.out_dir / "index.html").exists()


def test_calibration_file_gives_the_runs_measurements(measured, tmp_path):
    sc, src, expected = measured
    recording = tmp_path / "lab_ros2"
    _write_ros2(recording, sc, src)
    out = tmp_path / "imported"
    topics = StereoTopics(TOPICS.left, TOPICS.right)  # no camera_info, no truth
    import_recording(
        ImportConfig(sc, out, recording, topics, src / "calibration.json", max_skew_ms=0.5)
    )
    frames, _ = read_table(out / "frames.parquet", "capturekit.frames/1")
    assert np.isnan(frames["r1_r2_position_x"]).all()
    measure(MeasureConfig(sc, out, "subpixel", quiet=True))
    got, _ = read_table(out / "measurements.parquet", "capturekit.measurements/1")
    ok = expected["status"] == "ok"
    np.testing.assert_array_equal(got["status"], expected["status"])
    # The same images (rgb8 → grey is exact for grey pixels) and calibration: the same pose
    # at frame 0, where the scenario's initial scene (the lighting the algorithms are told,
    # without a truth topic) is the run's; later the chaser has moved a little from it, and
    # the side walls' model (its Sun direction in Σ_R1) with it: 0.3 mm by frame 8.
    assert got["r1_r2_position_x"][0] == expected["r1_r2_position_x"][0]
    np.testing.assert_allclose(
        got["r1_r2_position_x"][ok], expected["r1_r2_position_x"][ok], atol=5e-4
    )


def test_bad_recordings_are_one_clear_error(measured, tmp_path):
    sc, src, _ = measured
    with pytest.raises(ArtifactError, match="recording not found"):
        Recording(tmp_path / "none.bag", TOPICS)
    recording = tmp_path / "lab_ros2"
    _write_ros2(recording, sc, src)
    with pytest.raises(ArtifactError, match="no topic /other/left"):
        Recording(recording, StereoTopics("/other/left", TOPICS.right))
    with pytest.raises(ArtifactError, match="no calibration"):
        import_recording(
            ImportConfig(sc, tmp_path / "x", recording, StereoTopics(TOPICS.left, TOPICS.right))
        )
    assert not (tmp_path / "x").exists()
    with pytest.raises(ArtifactError, match="no stereo pair"):
        import_recording(ImportConfig(sc, tmp_path / "y", recording, TOPICS, max_skew_ms=0.1))


def test_run_on_an_imported_folder_does_not_simulate_over_it(measured, tmp_path):
    """The manifest records the import (``imported_from``): ``capturekit run`` skips the
    stages that simulate (simulate, calibrate, render, replay), runs the others on the
    recording and leaves its artifacts as imported; asked for one of those stages, or
    running it alone, is one clear error."""
    from capturekit.errors import RunFolderError
    from capturekit.io.manifest import sha256_file
    from capturekit.stages.run import MissionConfig, run_mission
    from capturekit.stages.simulate import SimulateConfig, simulate

    sc, src, _ = measured
    recording = tmp_path / "lab_ros2"
    _write_ros2(recording, sc, src)
    out = tmp_path / "imported"
    import_recording(ImportConfig(sc, out, recording, TOPICS, max_skew_ms=0.5))
    names = ("images/images_0.mcap", "frames.parquet", "calibration.json", "scenario.toml")
    imported = {n: sha256_file(out / n) for n in names}
    with pytest.raises(RunFolderError, match=r"imported from .*lab_ros2.*stage render would"):
        run_mission(MissionConfig(sc, out, quiet=True, stages=("render", "measure")))
    with pytest.raises(RunFolderError, match=r"imported from .*`capturekit simulate` would"):
        simulate(SimulateConfig(sc, out, quiet=True))
    result = run_mission(MissionConfig(sc, out, quiet=True, workers=1, initial_seeds=0))
    outcomes = {o.name: o for o in result.outcomes}
    for name in ("simulate", "calibrate", "render", "replay"):
        assert not outcomes[name].ran and outcomes[name].reason == f"imported from {recording}"
    assert all(outcomes[n].ran for n in ("measure", "pictures", "bench_vision", "report"))
    assert {n: sha256_file(out / n) for n in names} == imported
    assert not (out / "truth.parquet").exists() and not (out / "closed_loop.parquet").exists()
    again = run_mission(MissionConfig(sc, out, quiet=True, workers=1, initial_seeds=0))
    assert not any(o.ran for o in again.outcomes)
