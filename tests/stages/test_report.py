"""capturekit report on a small run: the files, the golden initial-state table, the closed
loop from a synthetic table with the schema's columns, two runs compared."""

import csv
import os
import re
from pathlib import Path

import numpy as np
import pytest

from capturekit.errors import ArtifactError
from capturekit.io.manifest import read_manifest, sha256_file
from capturekit.io.published import read_published
from capturekit.io.verify import NO_VERIFY_ENV
from capturekit.report.build import snapshot_times
from capturekit.report.run_data import load_run
from capturekit.stages.report import CompareConfig, ReportConfig, compare, report
from tests.report.synthetic import write_closed_loop

pytest.importorskip("moderngl")
pytest.importorskip("matplotlib")

GOLDEN = Path(__file__).parent / "golden" / "initial_state_paper2010_2s.csv"


def rows(path):
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def links(html):
    return re.findall(r'(?:src|href)="([^"#]+)"', html)


def test_report_of_a_mission_run(mission_run):
    config, _ = mission_run
    out = config.run_dir / "report"
    html = (out / "index.html").read_text()
    assert "<script" not in html and "http://" not in html and "https://" not in html
    for link in links(html):  # self-contained: every image and table beside the page
        assert (out / link).is_file(), link
    assert {
        "fig07_left_image.png",
        "steps_support.png",
        "steps_features.png",
        "mission.gif",
        "fig16_pose_tracking.png",
        "fig17_tracking_errors.png",
        "fig18_joint_angles.png",
        "fig19_ee_capture.png",
        "fig20_22_snapshots.png",
        "initial_state.csv",
        "measurement_errors.csv",
        "vision_benchmark.csv",
        "manifest_stages.csv",
        "report.md",
    } <= {p.name for p in out.iterdir()}
    md = (out / "report.md").read_text()
    assert "The closed loop was not run" not in md and "(fig16_pose_tracking.png)" in md
    # The animation follows the closed loop's rows (0 … 2.9 s) at 2 Hz: six frames.
    from PIL import Image

    with Image.open(out / "mission.gif") as gif:
        assert gif.n_frames == 6 and gif.size == (480, 360)
    snaps = [np.asarray(Image.open(out / f"snapshot_{k}.png")) for k in (1, 2, 3)]
    assert all(s.shape == (600, 800) and s.max() > 100 for s in snaps)  # both spacecraft lit
    assert "the end of the run (the run ends before 43.25 s)" in md
    # The report records itself: its files and their checksums.
    entry = read_manifest(config.run_dir)["stages"]["report"]
    assert entry["artifacts"]["report/index.html"]["sha256"] == sha256_file(out / "index.html")
    bench = rows(out / "vision_benchmark.csv")
    assert [r["algorithm"] for r in bench] == ["paper", "subpixel"]


def test_report_of_a_run_without_the_closed_loop(mission_run, tmp_path):
    import shutil

    from capturekit.stages.report import ReportConfig, report

    config, _ = mission_run
    run = tmp_path / "run"
    shutil.copytree(config.run_dir, run)
    for name in ("closed_loop.parquet", "events.json"):
        (run / name).unlink()
    shutil.rmtree(run / "closed_loop")
    shutil.rmtree(run / "report")
    report(ReportConfig(run, config.scenario, quiet=True))
    out = run / "report"
    names = {p.name for p in out.iterdir()}
    assert {"approach_truth.png", "joint_angles_truth.png"} <= names
    md = (out / "report.md").read_text()
    assert "The closed loop was not run" in md and "(fig16_pose_tracking.png)" not in md
    assert "t = 2.00 s, the end of the run (no events.json: the closed loop was not run)" in md


def test_the_initial_state_table_against_the_paper_and_the_golden_numbers(mission_run):
    """Truth = the paper's Eqs. 32–33; the measured frame 0 and its errors = the golden
    numbers of this deterministic run (regenerate: CAPTUREKIT_UPDATE_GOLDEN=1)."""
    config, _ = mission_run
    table = rows(config.run_dir / "report" / "initial_state.csv")
    assert len(table) == 12
    for r in table:
        tol = 1e-4 if r["unit"] == "m" else (1e-4 if r["frame"] == "R1→R2" else 0.02)
        assert float(r["truth (ours)"]) == pytest.approx(
            float(r["truth (paper, Eqs. 32–33)"]), abs=tol
        )
    measured = "measured (ours, subpixel, frame 0)"
    keys = ("frame", "axis", "unit", measured, "truth − measured (ours)")
    if os.environ.get("CAPTUREKIT_UPDATE_GOLDEN"):
        with GOLDEN.open("w", newline="") as fh:
            w = csv.DictWriter(fh, keys, extrasaction="ignore", lineterminator="\n")
            w.writeheader()
            w.writerows(table)
    golden = rows(GOLDEN)
    assert [(g["frame"], g["axis"]) for g in golden] == [(r["frame"], r["axis"]) for r in table]
    for g, r in zip(golden, table, strict=True):
        tol = 5e-4 if r["unit"] == "m" else 0.05  # 0.5 mm, 0.05°
        for key in keys[3:]:
            assert float(r[key]) == pytest.approx(float(g[key]), abs=tol), (
                r["frame"],
                r["axis"],
                key,
            )
    # The main claim: far better than the paper's single measurement (Eqs. 36–37).
    r2 = [r for r in table if r["frame"] == "R1→R2"]
    ours = np.array([float(r["truth − measured (ours)"]) for r in r2])
    paper = np.array([float(r["truth − measured (paper, Eqs. 36–37)"]) for r in r2])
    assert np.linalg.norm(ours[:3]) < 0.3 * np.linalg.norm(paper[:3])
    assert np.abs(ours[3:]).max() < np.abs(paper[3:]).max()
    assert "RMS error, subpixel, 3 draws" in table[0]


def test_report_with_a_closed_loop(mission_copy, monkeypatch):
    run = mission_copy.run_dir
    write_closed_loop(run, "cpc")
    # A synthetic closed loop written over the replay's: not what the manifest recorded.
    monkeypatch.setenv(NO_VERIFY_ENV, "1")
    result = report(ReportConfig(run, quiet=True))
    names = set(result.files)
    assert {
        "fig16_pose_tracking.png",
        "fig17_tracking_errors.png",
        "fig18_joint_angles.png",
        "fig19_ee_capture.png",
        "propellant.png",
        "tracking_errors.csv",
        "events.csv",
        "capture.csv",
    } <= names
    assert "approach_truth.png" not in names
    tracking = {(r["region"], r["run"]): r for r in rows(run / "report" / "tracking_errors.csv")}
    assert float(tracking["approach", "run"]["largest component (m)"]) == pytest.approx(
        0.01, abs=2e-4
    )
    assert float(tracking["approach", "paper (bound)"]["largest component (m)"]) == 0.045
    events = {r["event"]: r for r in rows(run / "report" / "events.csv")}
    assert events["captured (s)"]["paper"] == "116.5" and events["captured (s)"]["run"] == "19.0"
    md = (run / "report" / "report.md").read_text()
    assert "The closed loop was not run" not in md
    snaps = snapshot_times(load_run(run), read_published())
    assert [s.time_s for s in snaps] == [20.0, 12.0, 19.0]  # the closed loop is 20 s long
    assert snaps[1].title == "desired pose reached, t = 12.00 s (Fig. 21)"


def test_compare_cpc_against_separated(mission_run, tmp_path):
    import shutil

    config, _ = mission_run
    a, b = tmp_path / "cpc", tmp_path / "separated"
    shutil.copytree(config.run_dir, a)
    shutil.copytree(config.run_dir, b)
    write_closed_loop(a, "cpc")
    write_closed_loop(b, "separated", planner_lag_s=2.0, error_scale=2.0)
    result = compare(CompareConfig(a, b))
    assert result.out_dir == tmp_path / "compare-cpc-separated"
    md = result.markdown_path.read_text()
    assert "### CP&C against separated" in md
    capture = {r[""]: r for r in rows(result.out_dir / "capture.csv")}
    assert float(capture["time to capture (s)"]["cpc"]) == pytest.approx(4.0)
    assert float(capture["time to capture (s)"]["separated"]) == pytest.approx(6.0)
    tracking = {(r["region"], r["run"]): r for r in rows(result.out_dir / "tracking_errors.csv")}
    ratio = float(tracking["approach", "separated"]["largest component (m)"]) / float(
        tracking["approach", "cpc"]["largest component (m)"]
    )
    assert ratio == pytest.approx(2.0, rel=0.02)
    assert {
        "fig16_pose_tracking.png",
        "fig17_tracking_errors.png",
        "measurement_errors.png",
        "approach_truth.png",
        "initial_errors.csv",
    } <= set(result.files)
    html = result.index_path.read_text()
    for link in links(html):
        assert (result.out_dir / link).is_file(), link


def test_a_broken_closed_loop_is_one_clear_error(mission_copy, monkeypatch):
    run = mission_copy.run_dir
    write_closed_loop(run)
    monkeypatch.setenv(NO_VERIFY_ENV, "1")  # its content checked, not its SHA-256
    from capturekit.io.parquet import read_table, write_table
    from tests.report.synthetic import SCHEMA, schema_columns

    cols, _ = read_table(run / "closed_loop.parquet", SCHEMA)
    specs = [s for s in schema_columns() if s.name != "err_attitude_y"]
    write_table(run / "closed_loop.parquet", cols, specs, SCHEMA)
    before = sha256_file(run / "report" / "index.html")
    with pytest.raises(ArtifactError, match="closed_loop.parquet: missing column 'err_attitude_y'"):
        report(ReportConfig(run, quiet=True))
    assert sha256_file(run / "report" / "index.html") == before  # the old report stays
    assert not list(run.glob(".report.tmp-*")) and not list(run.glob(".staging-*"))


def test_a_closed_loop_written_over_the_recorded_one_is_refused(mission_copy):
    """The report verifies its inputs: a closed_loop.parquet that is not the one replay
    recorded is one clear error naming it, and the old report stays."""
    run = mission_copy.run_dir
    write_closed_loop(run)
    before = sha256_file(run / "report" / "index.html")
    with pytest.raises(ArtifactError, match="closed_loop.parquet: SHA-256 differs .* replay"):
        report(ReportConfig(run, quiet=True))
    assert sha256_file(run / "report" / "index.html") == before


def test_a_long_mission_is_animated_in_at_most_the_frames_given(mission_copy):
    """The animation's frames are bounded (``animation_max_frames``): a longer mission is
    drawn at a lower rate and played faster in proportion, the GIF's frame time kept."""
    from PIL import Image

    from capturekit.stages.report import _animation_hz

    config = ReportConfig(mission_copy.run_dir, quiet=True, animation_max_frames=4)
    assert _animation_hz(config, 1.0) == 2.0  # 3 frames at 2 Hz: within the bound
    assert _animation_hz(config, 3600.0) == pytest.approx(3 / 3600.0)
    result = report(config)  # the closed loop is 2.9 s long: 6 frames at 2 Hz, 4 here
    with Image.open(result.out_dir / "mission.gif") as gif:
        assert gif.n_frames == 4
        assert gif.info["duration"] == 50  # 1000 / (2 Hz × 10×)
    md = result.markdown_path.read_text()
    hz = 3 / 2.9
    assert f"{hz:g} frames per simulated second, played {10 * 2 / hz:g}× faster" in md


def test_not_a_run_folder(tmp_path):
    with pytest.raises(ArtifactError, match="run folder not found"):
        report(ReportConfig(tmp_path / "nope"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ArtifactError, match="not a run folder"):
        report(ReportConfig(tmp_path / "empty"))
