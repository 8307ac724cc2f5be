"""The closed-loop stage: outputs as documented, reproducible, the three sensing modes."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pandas as pd
import pytest

from tests.conftest import REPO, short

pytest.importorskip("dartpy")

from capturekit.io.events import read_events
from capturekit.stages.replay import ReplayConfig, Sensing, replay


def _short(duration_s, *extra):
    return short(1.0, f"closed_loop.duration_s={duration_s}", *extra)


@pytest.fixture(scope="module")
def truth_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("replay") / "run"
    result = replay(ReplayConfig(_short(6.0), run, sensing=Sensing.TRUTH, quiet=True))
    return run, result


def _doc_patterns():
    text = (REPO / "docs" / "closed-loop-schema.md").read_text()
    table = text.split("## Table columns")[1].split("## events.json")[0]
    names = []
    for line in table.splitlines():
        if line.startswith("| `"):
            names += re.findall(r"`([^`]+)`", line.split("|")[1])
    pats = []
    for n in names:
        rx = re.escape(n).replace(r"\*", "[a-z]").replace(r"1\.\.6", "[1-6]")
        rx = rx.replace(r"01\.\.NN", r"\d\d")
        pats.append(re.compile(rx + "$"))
    return pats


def test_the_table_has_exactly_the_documented_columns(truth_run):
    run, _ = truth_run
    df = pd.read_parquet(run / "closed_loop.parquet")
    pats = _doc_patterns()
    for col in df.columns:
        assert any(p.match(col) for p in pats), f"{col} is not documented"
    for p in pats:
        assert any(p.match(c) for c in df.columns), f"{p.pattern} is documented, not written"
    assert df["time"].diff().dropna().round(9).unique().tolist() == [0.1]
    assert set(df["phase"]) <= {"acquire", "approach", "station_keep", "capture", "captured"}
    assert df["phase"].iloc[0] == "acquire" and df["phase"].iloc[-1] == "approach"


def test_events_and_bag(truth_run):
    run, result = truth_run
    events = json.loads((run / "events.json").read_text())
    assert events == result.events.to_dict()
    assert read_events(run / "events.json") == result.events
    assert events["schema"] == "capturekit.events/2"
    # Truth sensing: every pose is the truth at its image time.
    me = events["measurement_error"]
    assert me["count"] == 22 and me["position_max_m"] < 1e-9 and me["attitude_max_deg"] < 1e-6
    for key in (
        "reached_desired_pose_s",
        "capture_started_s",
        "captured_s",
        "success",
        "min_clearance_m",
        "collisions",
        "propellant_kg",
        "tracking",
        "nees",
    ):
        assert key in events
    assert events["reached_desired_pose_s"] is None and events["success"] is False
    assert events["propellant_kg"] > 0
    # The first pose arrives at 0.5 s; the approach waits for the filter to converge.
    assert 0.5 < events["approach_started_s"] < 6.0
    df0 = pd.read_parquet(run / "closed_loop.parquet")
    acq = df0[df0["phase"] == "acquire"]
    assert (acq[[f"thruster_on_ms_{i:02d}" for i in range(1, 13)]].to_numpy() == 0).all()
    # GNC instants 0 … 5.9 s: the images of 0 … 5.25 s have arrived (0.5 s latency).
    assert events["measurements"]["frames"] == 22 == events["measurements"]["accepted"]

    from rosbags.highlevel import AnyReader

    from capturekit.io.rosbag import storage_file

    df = pd.read_parquet(run / "closed_loop.parquet")
    with AnyReader([storage_file(run / "closed_loop")]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/truth/target_pose"] == len(df)
    assert counts["/nav/target_pose"] == int(df["est_r1_r2_position_x"].notna().sum())
    assert counts["/vision/target_pose"] == int(df["meas_r1_r2_position_x"].notna().sum()) == 22
    assert counts["/joint_states"] == counts["/tf"] == len(df)


def test_same_seed_same_table(truth_run, tmp_path):
    run, _ = truth_run
    replay(ReplayConfig(_short(6.0), tmp_path / "again", sensing=Sensing.TRUTH, quiet=True))
    a = pd.read_parquet(run / "closed_loop.parquet")
    b = pd.read_parquet(tmp_path / "again" / "closed_loop.parquet")
    pd.testing.assert_frame_equal(a, b)
    other = replay(
        ReplayConfig(
            _short(6.0, "scenario.seed=7"), tmp_path / "seed7", sensing=Sensing.TRUTH, quiet=True
        )
    )
    c = pd.read_parquet(other.table_path)
    assert not np.allclose(a["est_gyro_bias_x"].dropna(), c["est_gyro_bias_x"].dropna())


def test_without_the_bag_the_table_and_events_are_the_same(truth_run, tmp_path):
    run, with_bag = truth_run
    dst = tmp_path / "run"
    shutil.copytree(run, dst)  # an earlier replay's bag is there: it must not stay
    result = replay(
        ReplayConfig(_short(6.0), dst, sensing=Sensing.TRUTH, write_bag=False, quiet=True)
    )
    assert not (dst / "closed_loop").exists()
    pd.testing.assert_frame_equal(
        pd.read_parquet(run / "closed_loop.parquet"), pd.read_parquet(result.table_path)
    )
    timing = {"wall_time_s", "realtime_factor"}
    a, b = with_bag.events.to_dict(), result.events.to_dict()
    assert {k: v for k, v in a.items() if k not in timing} == {
        k: v for k, v in b.items() if k not in timing
    }
    listed = json.loads((dst / "manifest.json").read_text())["stages"]["replay"]["artifacts"]
    assert "closed_loop" not in listed and "closed_loop.parquet" in listed


def test_an_outage_is_coasted_through(tmp_path):
    sc = _short(9.0, "vision.outages=[{start_s = 3.0, end_s = 5.0}]")
    r = replay(ReplayConfig(sc, tmp_path / "run", sensing=Sensing.TRUTH, quiet=True))
    df = pd.read_parquet(r.table_path)
    out = df[df["meas_status"] == "out_of_view"]
    assert np.allclose(out["meas_time"], np.arange(3.0, 5.0, 0.25))
    std = df.set_index("time")["std_position_y"]
    # Coasting: the uncertainty grows through the outage and shrinks once poses return.
    assert std.loc[5.4] > 1.5 * std.loc[3.4]
    assert std.loc[8.5] < std.loc[5.4] / 1.5
    err = np.linalg.norm(df[[f"err_position_{c}" for c in "xyz"]].to_numpy(), axis=1)
    assert err[df["time"] > 7.0].max() < 0.005


def test_vision_in_the_loop(run, tmp_path):
    sc, src = run
    dst = tmp_path / "run"
    shutil.copytree(src, dst)
    sc = _short(3.0, "closed_loop.render_workers=1")
    r = replay(ReplayConfig(sc, dst, sensing=Sensing.VISION, algorithm="subpixel", quiet=True))
    m = r.events.measurements
    assert m.frames == 10 and m.ok >= 9  # images of 0 … 2.25 s arrive by 2.9 s
    me = r.events.measurement_error
    assert me.count >= 9 and me.position_rms_m is not None and me.position_rms_m < 0.03
    assert me.attitude_rms_deg is not None and me.position_rms_xyz_m is not None
    df = pd.read_parquet(r.table_path)
    err = np.linalg.norm(df[[f"err_position_{c}" for c in "xyz"]].to_numpy(), axis=1)
    assert np.nanmax(err) < 0.03


def test_vision_pipeline_gives_the_in_process_results_bit_for_bit(run, tmp_path):
    """Rendering workers and the measuring process (``stages._vision_pipeline``) against
    rendering and measuring in the loop's own process, with only the tracker's pixels
    rendered (``render_regions``) and with whole pairs: the same table, bit for bit (an
    outage included: its frames are rendered with the target away, and the support is
    looked for again in whole pairs after it)."""
    sc, src = run
    tables, results = [], []
    for k, (in_process, regions) in enumerate(((True, True), (True, False), (False, True))):
        dst = tmp_path / f"run{k}"
        shutil.copytree(src, dst)
        sc = _short(
            3.0, "closed_loop.render_workers=2", "vision.outages=[{start_s=1.0, end_s=1.5}]"
        )
        config = ReplayConfig(
            sc, dst, render_in_process=in_process, render_regions=regions, quiet=True
        )
        r = replay(config)
        tables.append(pd.read_parquet(r.table_path))
        results.append(r)
    pd.testing.assert_frame_equal(tables[0], tables[1])
    pd.testing.assert_frame_equal(tables[0], tables[2])
    df = tables[2]
    in_outage = (df["meas_time"] >= 1.0) & (df["meas_time"] < 1.5)
    assert in_outage.sum() == 2 and (df["meas_status"][in_outage] != "ok").all()
    assert (df["meas_status"][df["meas_time"] >= 1.5] == "ok").sum() >= 3
    for r in results:
        assert r.loop_wall_s is not None and 0 < r.loop_wall_s < r.wall_time_s
        assert r.vision_wait_s is not None and 0 <= r.vision_wait_s < r.loop_wall_s
        assert r.approach_wall_s is None  # 3 s: the desired pose is far
    # Tracked frames drew the support's surroundings only; whole pairs drew every pixel.
    share = results[0].rendered_share
    assert share is not None and 0.05 < share < 0.6
    assert results[1].rendered_share == 1.0 and results[2].rendered_share is None
    assert results[0].vision_start_wait_s == 0.0  # nothing to start in the loop's process
    assert results[2].vision_start_wait_s is not None and results[2].vision_start_wait_s > 0


def test_a_camera_drift_spec_widens_the_covariance_not_the_flight(run, tmp_path):
    """``navigation.calibration_drift``: the estimate's covariance gains the drift's pose
    error (so its NEES falls); the filter, the commands and every other column are the
    same bit for bit."""
    _, src = run
    tables = []
    for k, extra in enumerate(
        ((), ("navigation.calibration_drift.right_attitude_std_deg=[0.005, 0.005, 0.005]",))
    ):
        dst = tmp_path / f"run{k}"
        shutil.copytree(src, dst)
        r = replay(ReplayConfig(_short(3.0, *extra), dst, render_in_process=True, quiet=True))
        tables.append(pd.read_parquet(r.table_path))
    plain, drift = tables
    others = [c for c in plain.columns if c != "nees"]
    pd.testing.assert_frame_equal(plain[others], drift[others])
    both = plain["nees"].notna() & drift["nees"].notna()
    assert both.sum() > 10
    assert (drift["nees"][both] <= plain["nees"][both] + 1e-9).all()
    assert (drift["nees"][both] < 0.9 * plain["nees"][both]).any()


def test_recorded_errors_are_replayed(run, tmp_path):
    from capturekit.stages.measure import MeasureConfig, measure

    sc, src = run
    dst = tmp_path / "rec"
    shutil.copytree(src, dst)
    measure(MeasureConfig(sc, dst, quiet=True))
    r = replay(ReplayConfig(_short(2.0), dst, sensing=Sensing.RECORDED, quiet=True))
    df = pd.read_parquet(r.table_path)
    meas = pd.read_parquet(dst / "measurements.parquet")
    frames = pd.read_parquet(dst / "frames.parquet")
    # Frame 0 (image at 0 s): the same position error on this run's truth at 0 s.
    row = df[df["meas_time"] == 0.0].iloc[0]
    rec_err = np.array(
        [meas[f"r1_r2_position_{c}"][0] - frames[f"r1_r2_position_{c}"][0] for c in "xyz"]
    )
    first = df.iloc[0]
    truth0 = np.array([first[f"r1_r2_position_{c}"] for c in "xyz"])
    got = np.array([row[f"meas_r1_r2_position_{c}"] for c in "xyz"]) - truth0
    np.testing.assert_allclose(got, rec_err, atol=1e-9)


def test_replay_without_a_calibration_is_one_line(tmp_path):
    from tests.test_cli import run_cli

    out = run_cli(["replay", "--run", str(tmp_path / "empty"), "--quiet"], cwd=tmp_path)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "calibration.json" in lines[0]


def test_unknown_algorithm_is_refused_before_work(tmp_path):
    from capturekit.errors import CaptureKitError

    with pytest.raises(CaptureKitError, match="--algorithm nope"):
        replay(ReplayConfig(_short(1.0), tmp_path / "r", algorithm="nope", quiet=True))


def _xyz(columns, prefix, mask=slice(None)):
    return np.column_stack([columns[f"{prefix}_{c}"][mask] for c in "xyz"])


def test_the_table_bag_and_events_read_back_and_agree(truth_run):
    """closed_loop.parquet (schema, units, rows), closed_loop.bag (topics, stamps, values)
    and events.json (counts and figures) of one run, read back, tell the same story."""
    import pyarrow.parquet as pq
    from rosbags.rosbag2 import Reader

    from capturekit.io.parquet import read_table
    from capturekit.io.ros_messages import TYPESTORE
    from capturekit.io.rosbag import read_joint_states, read_pose_series
    from capturekit.stages._replay_table import closed_loop_columns
    from capturekit.stages.replay import CLOSED_LOOP_SCHEMA

    run, _ = truth_run
    columns, meta = read_table(run / "closed_loop.parquet", CLOSED_LOOP_SCHEMA)
    events = json.loads((run / "events.json").read_text())
    specs = closed_loop_columns(12)
    assert list(columns) == [s.name for s in specs]
    schema = pq.read_schema(run / "closed_loop.parquet")
    for spec in specs:
        assert schema.field(spec.name).metadata[b"unit"].decode() == spec.unit, spec.name
    expected = ("truth", _short(6.0).seed)
    assert (meta["sensing"], meta["seed"]) == (events["sensing"], events["seed"]) == expected
    # 6 s at 10 Hz: GNC instants 0 … 5.9 s.
    time = columns["time"]
    np.testing.assert_allclose(time, np.arange(60) * 0.1, atol=1e-9)

    bag = run / "closed_loop"
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert set(counts) == {
        "/truth/target_pose", "/truth/capture_pose", "/nav/target_pose", "/vision/target_pose",
        "/thrusters/wrench", "/thrusters/command", "/thrusters/on_ms", "/imu/gyro",
        "/nav/error/position", "/nav/error/attitude", "/wrist/wrench",
        "/joint_states", "/tf", "/tf_static", "/robot_description", "/target_description",
    }  # fmt: skip
    # The wrist force/torque sensor: one reading per row, the table's, in link 6's frame.
    assert counts["/wrist/wrench"] == time.size
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == "/wrist/wrench"]
        wrenches = [
            TYPESTORE.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages(conns)
        ]
    assert {w.header.frame_id for w in wrenches} == {"link6"}
    forces = np.array([[w.wrench.force.x, w.wrench.force.y, w.wrench.force.z] for w in wrenches])
    np.testing.assert_array_equal(forces, _xyz(columns, "wrist_force"))
    # No contact in these 6 s: the sensor's noise only, well under the contact threshold.
    noise = _short(6.0).chaser.wrist_sensor.force_noise_n
    assert 0.0 < np.abs(forces).max() < 6 * noise
    assert np.all(columns["wrist_force_peak"] < 10 * noise)
    assert meta["epoch_utc"] == _short(6.0).simulation.epoch_utc
    epoch_ns = _short(6.0).simulation.epoch_ns
    stamps_ns = np.round(time * 1e9).astype(np.int64) + epoch_ns
    truth = read_pose_series(bag, "/truth/target_pose")
    assert truth.frame_id == "r1" and truth.epoch_ns == epoch_ns
    np.testing.assert_array_equal(truth.stamps_ns, stamps_ns)
    capture = read_pose_series(bag, "/truth/capture_pose")
    np.testing.assert_array_equal(capture.positions_xyz, _xyz(columns, "r1_cap_position"))
    np.testing.assert_array_equal(truth.positions_xyz, _xyz(columns, "r1_r2_position"))
    estimated = np.isfinite(columns["est_r1_r2_position_x"])
    assert 0 < estimated.sum() < time.size  # no estimate before the first pose
    nav = read_pose_series(bag, "/nav/target_pose")
    np.testing.assert_array_equal(nav.stamps_ns, stamps_ns[estimated])
    np.testing.assert_array_equal(nav.positions_xyz, _xyz(columns, "est_r1_r2_position", estimated))
    # Vision poses are stamped with their image time.
    measured = np.isfinite(columns["meas_r1_r2_position_x"])
    vision = read_pose_series(bag, "/vision/target_pose")
    assert vision.stamps_ns.size == measured.sum() == events["measurements"]["ok"]
    np.testing.assert_array_equal(
        vision.stamps_ns,
        np.round(columns["meas_time"][measured] * 1e9).astype(np.int64) + epoch_ns,
    )
    np.testing.assert_array_equal(
        vision.positions_xyz, _xyz(columns, "meas_r1_r2_position", measured)
    )
    assert columns["meas_accepted"].sum() == events["measurements"]["accepted"]
    # The covariances: the filter's 1σ columns squared on the diagonal, the filter's R.
    from capturekit.core.gnc.navigation import vision_measurement_covariance

    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("target_pose")]
        msgs = {c.topic: [] for c in conns}
        for c, _, raw in reader.messages(connections=conns):
            msgs[c.topic].append(TYPESTORE.deserialize_cdr(raw, c.msgtype))
    nav_cov = np.array([m.pose.covariance.reshape(6, 6) for m in msgs["/nav/target_pose"]])
    std = np.column_stack(
        [columns[f"std_{k}_{c}"][estimated] for k in ("position", "attitude") for c in "xyz"]
    )
    np.testing.assert_allclose(np.diagonal(nav_cov, axis1=1, axis2=2), std**2, rtol=1e-12)
    first = msgs["/vision/target_pose"][0].pose.covariance.reshape(6, 6)
    T = np.eye(4)
    T[:3, 3] = vision.positions_xyz[0]
    np.testing.assert_allclose(
        first, vision_measurement_covariance(_short(6.0).navigation, T), rtol=1e-12
    )
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == "/imu/gyro"]
        imu = [TYPESTORE.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
    rates = np.array(
        [[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for m in imu]
    )
    np.testing.assert_array_equal(rates, _xyz(columns, "gyro_rate"))
    assert imu[0].orientation_covariance[0] == -1.0 and imu[0].angular_velocity_covariance[0] > 0
    joint_stamps, joints = read_joint_states(bag, "/joint_states")
    np.testing.assert_array_equal(joint_stamps, stamps_ns)
    angles = np.column_stack([columns[f"joint_angle_{j}"] for j in range(1, 7)])
    np.testing.assert_array_equal(joints, angles)

    # events.json's figures are those of the table's approach rows.
    phase = columns["phase"]
    approach = np.isin(phase, ["approach", "station_keep"]) & estimated
    assert events["approach_started_s"] == pytest.approx(time[approach][0])
    overall = events["tracking"]["overall"]
    assert overall["samples"] == approach.sum()
    pos_err = np.linalg.norm(_xyz(columns, "err_position", approach), axis=1)
    att_err = np.linalg.norm(_xyz(columns, "err_attitude", approach), axis=1)
    assert overall["position_max_m"] == pytest.approx(pos_err.max(), rel=1e-12)
    assert overall["attitude_max_deg"] == pytest.approx(att_err.max(), rel=1e-12)
    nees = events["nees"]
    assert nees["dof"] == 6 and nees["samples"] == approach.sum()
    assert nees["mean"] == pytest.approx(columns["nees"][approach].mean(), rel=1e-12)
    assert nees["lower"] < 6.0 < nees["upper"]


def test_the_paper_mission_is_captured_on_ideal_measurements(tmp_path):
    """The whole mission, approach and capture, with ideal poses (vision: the closing note)."""
    from tests.conftest import load_scenario

    r = replay(ReplayConfig(load_scenario(), tmp_path / "run", sensing=Sensing.TRUTH, quiet=True))
    ev = r.events.to_dict()
    assert ev["success"] and ev["planner"] == "cpc"
    assert ev["reached_desired_pose_s"] < ev["capture_started_s"] < ev["captured_s"] < 130.0
    assert ev["collisions"] == [] and ev["min_clearance_m"] > 0.005
    assert ev["capture"]["ee_error_at_grasp_m"] < 0.005
    df = pd.read_parquet(r.table_path)
    phases = df["phase"].tolist()
    assert phases.index("capture") < phases.index("captured") and phases[-1] == "captured"
    during = df[df["phase"] == "capture"]
    assert np.ptp(during["joint_command_2"]) > 0.1  # the arm moved
    # Exact poses: the scale matched to their innovations falls to its bound before the
    # capture; with the arm in front of the cameras each R is used as given.
    lo = load_scenario().navigation.noise_scale_bounds[0]
    assert df[df["phase"] == "station_keep"]["meas_noise_scale"].min() == pytest.approx(lo)
    assert (during["meas_noise_scale"] == 1.0).all()
    # No contact: the wrist sensor read its noise only.
    assert during["wrist_force_peak"].max() < 10 * load_scenario().chaser.wrist_sensor.force_noise_n
    # Captured: the base's relative control stops, the thrusters are off.
    after = df[df["phase"] == "captured"]
    assert (after[[f"thruster_on_ms_{i:02d}" for i in range(1, 13)]].to_numpy() == 0).all()
    ee = np.linalg.norm(after[[f"ee_cap_position_{c}" for c in "xyz"]].to_numpy(), axis=1)
    assert ee.max() < 0.01  # Σ_E stays on Σ_Cap (the grasp pose's position) once welded
    # Held, the estimate needs no image: none is taken after the grasp (the GNC's first
    # instant that sees it), those taken before still arrive after their latency.
    assert df["meas_time"].max() < ev["captured_s"] + 0.25
    late = df[df["time"] > ev["captured_s"] + load_scenario().vision.latency_s + 0.25]
    assert len(late) > 0 and (late["meas_status"] == "none").all()


def test_an_outage_holds_the_approach_and_events_count_it(tmp_path):
    """No pose for longer than approach.hold_after_s: phase hold, the reference held, and
    events.json's holds and hold_s; the approach goes on once poses return."""
    run = tmp_path / "run"
    sc = _short(16.0, "vision.outages=[{start_s = 6.0, end_s = 11.0}]", "approach.hold_after_s=3.0")
    result = replay(ReplayConfig(sc, run, sensing=Sensing.TRUTH, quiet=True))
    df = pd.read_parquet(run / "closed_loop.parquet")
    held = df[df["phase"] == "hold"]
    ev = result.events
    assert ev.holds == 1 and len(held) > 0
    # The last pose before the outage (image 5.75 s) is fused at 6.3 s: held from 9.4 s
    # until the filter has converged again on the poses after it (the first, of image
    # 11.0 s, fused at 11.5 s).
    assert held["time"].iloc[0] == pytest.approx(9.4)
    assert 11.5 <= held["time"].iloc[-1] < 13.0
    assert ev.hold_s == pytest.approx(held["time"].iloc[-1] + 0.1 - held["time"].iloc[0])
    ref = held[[f"ref_r1_r2_position_{c}" for c in "xyz"]].to_numpy()
    assert np.isfinite(ref).all() and (ref == ref[0]).all()
    assert df["phase"].iloc[-1] == "approach"
    assert json.loads((run / "events.json").read_text())["holds"] == 1
