"""The closed-loop stage: outputs as documented, reproducible, the three sensing modes."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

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
    with AnyReader([storage_file(run / "closed_loop.bag")]) as reader:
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


def test_docs_name_the_stage():
    assert (REPO / "docs" / "closed-loop-schema.md").exists()
    assert Path(REPO / "capturekit" / "stages" / "replay.py").exists()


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
    # Captured: the base's relative control stops, the thrusters are off.
    after = df[df["phase"] == "captured"]
    assert (after[[f"thruster_on_ms_{i:02d}" for i in range(1, 13)]].to_numpy() == 0).all()
    ee = np.linalg.norm(after[[f"ee_cap_position_{c}" for c in "xyz"]].to_numpy(), axis=1)
    assert ee.max() < 0.01  # Σ_E stays on Σ_Cap (the grasp pose's position) once welded
