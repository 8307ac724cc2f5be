"""The report's tables and figures of merit, on synthetic tables with known answers."""

import csv
import io

import numpy as np
import pytest

from capturekit.io.published import read_published
from capturekit.report.metrics import (
    capture_metrics,
    euler_deg,
    initial_state,
    measurement_errors,
    tracking_errors,
)
from capturekit.report.page import Page, to_html, to_markdown
from capturekit.report.tables import (
    Table,
    bench_table,
    capture_table,
    events_table,
    initial_state_table,
    manifest_tables,
    measurement_error_table,
    tracking_error_table,
)
from tests.report.synthetic import closed_loop_columns, events, typed_events


@pytest.fixture(scope="module")
def published():
    return read_published()


def test_table_formats():
    t = Table("t", "T", ("name", "value", "flag"), (("a|b", 1.23456, True), ("c", None, False)))
    md = t.markdown()
    assert "| a\\|b | 1.2346 | yes |" in md and "| c | — | no |" in md
    assert md.splitlines()[1] == "|---|---:|---|"
    rows = list(csv.reader(io.StringIO(t.csv_text())))
    assert rows == [["name", "value", "flag"], ["a|b", "1.23456", "True"], ["c", "", "False"]]
    assert '<td class="num">1.2346</td>' in t.html() and "<th>flag</th>" in t.html()
    assert t.row("c") == ("c", None, False) and t.column("value") == [1.23456, None]
    with pytest.raises(ValueError, match="has 2 cells"):
        Table("bad", "B", ("a", "b", "c"), (("x", 1),))


def test_page_is_self_contained():
    page = Page("Title <x>", "sub `code`")
    page.section("One").text("a `b` c").image("f.png", "cap").table(
        Table("t", "T", ("a",), ((1.0,),)), "t.csv"
    )
    text = to_html(page)
    assert "<script" not in text and "http" not in text
    assert "Title &lt;x&gt;" in text and "<code>b</code>" in text
    assert '<img src="f.png"' in text and '<a href="t.csv">CSV</a>' in text
    md = to_markdown(page)
    assert "![cap](f.png)" in md and "### T ([CSV](t.csv))" in md


def test_tracking_errors_overall_and_close(published):
    cl = closed_loop_columns(error_scale=1.0)
    e = tracking_errors(cl)
    assert e.time_s[0] == pytest.approx(0.5)  # no estimate before
    s = e.stats()
    assert s["position_axis_max_m"] == pytest.approx(0.01, abs=2e-4)
    assert s["position_max_m"] <= np.sqrt(3) * 0.01 + 1e-9
    near = e.region(2.0)
    assert near.distance_m.max() < 2.0 and near.time_s.size < e.time_s.size
    t = tracking_error_table([("run", e)], published)
    assert t.row("approach", "paper (bound)")[5] == pytest.approx(0.045)
    assert t.row("closer than 2 m", "paper (bound)")[8] == pytest.approx(1.5)
    assert t.row("approach", "run")[2] == e.time_s.size
    assert t.row("approach", "run")[5] == pytest.approx(s["position_axis_max_m"])


def test_capture_metrics_and_the_cpc_against_separated_table():
    a = capture_metrics(closed_loop_columns(), events("cpc"))
    assert a.time_to_capture_s == pytest.approx(4.0)
    assert a.ee_position_error_m == pytest.approx(0.0, abs=1e-12)  # at the grasp
    assert a.base_position_disturbance_m == pytest.approx(0.008, abs=1e-6)  # 2 mm/s for 4 s
    assert a.base_attitude_disturbance_deg == pytest.approx(0.0, abs=1e-9)
    b = capture_metrics(closed_loop_columns(planner_lag_s=2.0), events("separated", 21.0))
    assert b.time_to_capture_s == pytest.approx(6.0)
    t = capture_table([("A", a), ("B", b)])
    assert t.title == "CP&C against separated"
    assert t.row("time to capture (s)")[1:] == (pytest.approx(4.0), pytest.approx(6.0))
    assert t.row("planner")[1:] == ("cpc", "separated")
    assert capture_table([("A", a)]).title == "The capture"


def test_capture_metrics_without_a_capture():
    cl = closed_loop_columns()
    cl["phase"] = np.where(cl["phase"] == "capture", "station_keep", cl["phase"])
    ev = events(captured_s=None) | {"capture_started_s": None}
    m = capture_metrics(cl, ev)
    assert m.capture_started_s is None and m.ee_position_error_m is None
    assert m.time_to_capture_s is None


def test_events_table_beside_the_paper(published):
    t = events_table(
        [("A", typed_events("cpc")), ("B", typed_events("separated", None)), ("C", None)],
        published,
    )
    assert t.columns == ("event", "paper", "A", "B", "C")
    assert t.row("captured (s)") == ("captured (s)", 116.5, 19.0, None, None)
    assert t.row("desired pose reached, estimate (s)")[1] == 68.25
    assert t.row("planner")[2:4] == ("cpc", "separated")
    assert t.row("contacts")[2] == 0 and t.row("NEES, mean")[2] == 11.5
    assert t.row("failure reason")[2:] == (None, "timeout", None)


def _frames_and_measurements(n=5, offset=0.002):
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    frames = {"frame": np.arange(n), "time": np.arange(n) * 0.25}
    meas = {
        "frame": np.arange(n),
        "time": np.arange(n) * 0.25,
        "status": np.array(["ok"] * (n - 1) + ["not_recognised"], object),
    }
    for prefix, p in (("r1_r2", [4.6, 0.7, 0.7]), ("r1_cap", [4.6, 0.68, 0.96])):
        for k, c in enumerate("xyz"):
            frames[f"{prefix}_position_{c}"] = np.full(n, p[k])
            meas[f"{prefix}_position_{c}"] = np.full(n, p[k] + (offset if c == "x" else 0.0))
        for k, c in enumerate("wxyz"):
            frames[f"{prefix}_quat_{c}"] = q[:, k]
            meas[f"{prefix}_quat_{c}"] = q[:, k]
    return frames, meas


def test_measurement_errors_over_ok_frames():
    frames, meas = _frames_and_measurements()
    m = measurement_errors(meas, frames, "x")
    assert (m.frames, m.ok) == (5, 4)
    assert m.summary("r1_r2").rms[0] == pytest.approx(0.002)
    t = measurement_error_table([("run", m)])
    assert t.row("R1→R2", "RMS")[3] == pytest.approx(2.0)  # mm
    assert t.row("R1→R2", "RMS")[2] == "4/5"
    t2 = measurement_error_table([("a", m), ("b", m)])
    assert t2.columns[0] == "run" and len(t2.rows) == 2 * len(t.rows)


def test_initial_state_table_signs_and_paper_columns(published):
    frames, meas = _frames_and_measurements()
    init = initial_state(meas, frames)
    truth, measured = init["r1_r2"]
    assert measured[0] - truth[0] == pytest.approx(0.002)
    draws = {"subpixel": (7, {"r1_r2": np.full(6, 0.5), "r1_cap": np.full(6, 0.25)})}
    t = initial_state_table(published, init, "subpixel", draws)
    row = t.row("R1→R2", "x")
    assert row[3] == 4.6256 and row[5] == 4.6372 and row[7] == -0.0116  # the paper's
    assert row[8] == pytest.approx(-0.002)  # truth − measured, the paper's sign
    assert t.columns[-1] == "RMS error, subpixel, 7 draws" and row[-1] == 0.5
    no_meas = initial_state(None, frames)
    assert np.all(np.isnan(no_meas["r1_cap"][1]))


def test_initial_state_wraps_euler_angles_to_the_truth():
    frames, meas = _frames_and_measurements()
    # A Cap attitude near ψ1 = 180°: the measured angle 1° across the wrap stays near it.
    from scipy.spatial.transform import Rotation

    for src, psi in ((frames, 179.5), (meas, -179.5)):
        q = Rotation.from_euler("ZYX", [psi, 0.0, 0.0], degrees=True).as_quat(canonical=True)
        for k, c in enumerate("xyzw"):
            src[f"r1_cap_quat_{c}"] = np.full(5, q[k])
    truth, measured = initial_state(meas, frames)["r1_cap"]
    assert truth[3] == pytest.approx(179.5) and measured[3] == pytest.approx(180.5)


def test_euler_deg_keeps_nan_rows():
    q = np.array([[1.0, 0.0, 0.0, 0.0], [np.nan] * 4])
    out = euler_deg(q)
    assert np.allclose(out[0], 0.0) and np.all(np.isnan(out[1]))


def test_bench_and_manifest_tables():
    rows = [
        {
            "algorithm": "paper",
            "frames": "9",
            "ok": "8",
            "ms_per_pair": "50.0",
            "ms_median": "49",
            "speed_score": "0.1",
            **{
                f"{k}_{a}_rms": "0.01"
                for k in ("r2", "cap")
                for a in ("x", "y", "z", "psi1", "psi2", "psi3")
            },
        },
    ]
    t = bench_table(rows)
    assert t.row("paper")[1] == "8/9" and t.row("paper")[5] == pytest.approx(10.0)  # mm
    manifest = {
        "stages": {
            "simulate": {
                "wall_time_s": 1.5,
                "artifacts": {
                    "truth.parquet": {
                        "sha256": "ab" * 32,
                        "bytes": 2_000_000,
                        "content_sha256": "cd" * 32,
                    }
                },
                "inputs": {},
            }
        },
        "versions": {"numpy": "2.0"},
    }
    stages, arts, versions = manifest_tables(manifest)
    assert stages.row("simulate") == ("simulate", 1.5, 1, 2.0, True)
    assert arts.row("simulate")[3:] == ("ab" * 8, "cd" * 8)
    assert versions.rows == (("numpy", "2.0"),)
