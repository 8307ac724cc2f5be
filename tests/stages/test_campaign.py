"""The campaign stage: runs as tasks, resumable, failures recorded, executors agree,
killed workers and killed campaigns lose no finished run."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from capturekit.core.camera.pinhole import PinholeCamera
from capturekit.core.campaign.spec import Executor
from capturekit.errors import CaptureKitError
from capturekit.io.calibration import read_calibration
from capturekit.io.campaign import finished_runs, read_summary
from capturekit.io.scenario_file import load_scenario
from capturekit.stages.campaign import (
    CampaignConfig,
    RerunConfig,
    campaign,
    differences,
    rerun,
)
from tests.conftest import REPO

pytest.importorskip("dartpy")

PAPER = REPO / "pipelines" / "paper2010.toml"

DISPERSIONS = """
[[dispersions]]
name = "chaser_position"
key = "chaser.initial.position"
distribution = "normal"
sigma = [0.2, 0.1, 0.1]

[[dispersions]]
name = "target_mode"
key = "target.mode"
distribution = "choice"
values = ["three_axis", "spin"]

[[dispersions]]
name = "noise_variance"
key = "noise.variance"
distribution = "uniform"
apply = "value"
low = 225.0
high = 900.0

[[dispersions]]
name = "focal_drift"
derived = "focal_scale"
distribution = "normal"
sigma = 0.001
"""

# Some runs get an invalid target mass: each is recorded with its error, the others run.
BAD_MASS = """
[[dispersions]]
name = "target_mass"
key = "target.mass"
distribution = "choice"
values = [1000.0, 1000.0, -5.0]
"""


def write_campaign(
    folder: Path,
    *,
    runs: int = 4,
    duration: float = 1.0,
    extra: str = "",
    mission: str = "",
    name: str = "c.toml",
) -> Path:
    path = folder / name
    path.write_text(
        f"""
[campaign]
name = "test"
scenario = "{PAPER}"
seed = 11
runs = {runs}
overrides = ["simulation.duration_s={duration}", "closed_loop.duration_s={duration}"]

[mission]
{mission or 'sensing = "truth"'}
{DISPERSIONS}{extra}"""
    )
    return path


def mtimes(out: Path) -> dict[int, tuple[int, int]]:
    return {i: (p.stat().st_mtime_ns, p.stat().st_ino) for i, p in finished_runs(out).items()}


def rows(out: Path) -> dict[int, dict]:
    frame = read_summary(out)
    return {int(r["run_index"]): _plain(r) for r in frame.to_dict("records")}


def _plain(row):
    return {
        k: (
            v.tolist()
            if isinstance(v, np.ndarray)
            else v.item()
            if isinstance(v, np.generic)
            else v
        )
        for k, v in row.items()
    }


def test_runs_are_recorded_one_part_each_failures_included_and_the_campaign_resumes(tmp_path):
    path = write_campaign(tmp_path, runs=6, extra=BAD_MASS)
    out = tmp_path / "out"
    result = campaign(CampaignConfig(path, out, quiet=True))
    assert (result.planned, result.skipped, result.ran) == (6, 0, 6)
    frame = read_summary(out)
    assert list(frame["run_index"]) == list(range(6))
    bad = frame["param.target_mass"] < 0
    assert bad.any() and (~bad).any(), "the seed should draw both masses"
    assert (frame.loc[bad, "status"] == "error").all()
    assert (frame.loc[bad, "error_type"] == "ScenarioError").all()
    assert frame.loc[bad, "error_message"].str.contains("target.mass: expected a value > 0").all()
    assert (frame.loc[~bad, "status"] == "ok").all()
    assert frame.loc[~bad, "series_sha256"].str.len().eq(64).all()
    assert result.errors == int(bad.sum()) and result.ok == int((~bad).sum())
    # Each finished run has its folder with the time series; bags are dropped.
    for i in frame.loc[~bad, "run_index"]:
        run = out / "runs" / f"run-{i:05d}"
        assert (run / "closed_loop.parquet").is_file() and (run / "events.json").is_file()
        assert not (run / "truth").exists()
    # The report: interval, failed runs with the command that reruns one.
    report = (out / "report.md").read_text()
    assert "Wilson score interval" in report
    for i in frame.loc[bad, "run_index"]:
        assert f"--rerun {i}" in report
    assert (out / "figures" / "campaign_capture_time.png").is_file()

    # Again: nothing to run, no part rewritten.
    before = mtimes(out)
    again = campaign(CampaignConfig(path, out, quiet=True))
    assert (again.skipped, again.ran) == (6, 0)
    assert mtimes(out) == before
    # More runs: only the new ones run; run i is the same whatever the number of runs.
    more = campaign(CampaignConfig(path, out, runs=8, quiet=True))
    assert (more.skipped, more.ran) == (6, 2)
    assert {i: m for i, m in mtimes(out).items() if i < 6} == before
    # Retrying the errors runs them (and only them) again.
    retry = campaign(CampaignConfig(path, out, runs=8, retry_errors=True, quiet=True))
    assert retry.ran == int((read_summary(out)["status"] == "error").sum())


def test_a_run_is_the_base_scenario_plus_its_overrides_and_drift_misses_the_calibration(
    tmp_path, paper
):
    path = write_campaign(tmp_path, runs=2)
    out = tmp_path / "out"
    campaign(CampaignConfig(path, out, quiet=True, report=False))
    row = rows(out)[1]
    world = load_scenario(out / "base_scenario.toml", row["overrides"] + row["drift_overrides"])
    recorded = load_scenario(out / "runs" / "run-00001" / "closed_loop.scenario.toml")
    assert recorded == world
    assert world.seed == row["seed"]
    assert list(world.chaser.initial.position) == [
        row[f"param.chaser_position.{c}"] + p
        for c, p in zip("xyz", paper.chaser.initial.position, strict=True)
    ]
    # The true cameras drifted; the chaser's calibration is of the undrifted ones.
    f_true = PinholeCamera.from_config(world.cameras).focal_px
    assert f_true == pytest.approx(row["param.focal_drift"] * 788.0, rel=1e-3)
    assert f_true != pytest.approx(PinholeCamera.from_config(paper.cameras).focal_px, rel=1e-5)
    cal = read_calibration(out / "runs" / "run-00001" / "calibration.json")
    assert cal.K_left[0, 0] == PinholeCamera.from_config(paper.cameras).focal_px


def test_local_pool_and_dask_give_identical_runs(tmp_path):
    pytest.importorskip("distributed")
    path = write_campaign(tmp_path, runs=4, duration=2.0)
    results = {}
    for name, executor, workers in (
        ("local", Executor.LOCAL, 1),
        ("pool", Executor.LOCAL, 2),
        ("dask", Executor.DASK, 2),
    ):
        out = tmp_path / name
        results[name] = campaign(CampaignConfig(path, out, None, executor, workers, quiet=True))
        assert results[name].ok == 4
    ref = rows(tmp_path / "local")
    for name in ("pool", "dask"):
        other = rows(tmp_path / name)
        assert sorted(other) == sorted(ref)
        for i in ref:
            assert not differences(ref[i], other[i]), (name, i, differences(ref[i], other[i]))
            assert other[i]["series_sha256"] == ref[i]["series_sha256"]
    # Dask: spawned nanny processes with one thread each, not this process.
    probes = results["dask"].executor.probes
    assert len(probes) == 2
    for p in probes:
        assert p["nthreads"] == 1 and p["nanny"] is True
        assert p["start_method"] == "spawn" and p["omp_num_threads"] == "1"
        assert p["profiler"] is False
        assert p["pid"] != os.getpid()
    pids = {p["pid"] for p in probes}
    assert {r["worker_pid"] for r in rows(tmp_path / "dask").values()} <= pids
    pool_pids = {r["worker_pid"] for r in rows(tmp_path / "pool").values()}
    assert os.getpid() not in pool_pids
    assert {p["start_method"] for p in results["pool"].executor.probes} == {"spawn"}


def test_rerun_reproduces_a_run_exactly(tmp_path):
    path = write_campaign(tmp_path, runs=3)
    out = tmp_path / "out"
    campaign(CampaignConfig(path, out, quiet=True, report=False))
    res = rerun(RerunConfig(path, out, 2, quiet=True))
    assert res.identical is True, res.differences
    assert res.run_dir == out / "reruns" / "run-00002"
    assert f"--set scenario.seed={res.row['seed']}" in res.command
    assert res.command.startswith("capturekit replay --run")
    with pytest.raises(CaptureKitError, match="the plan has runs 0 to 2"):
        rerun(RerunConfig(path, out, 3))


def test_a_folder_of_another_campaign_is_refused(tmp_path):
    out = tmp_path / "out"
    campaign(CampaignConfig(write_campaign(tmp_path, runs=1), out, quiet=True, report=False))
    other = write_campaign(tmp_path, runs=1, duration=1.5, name="other.toml")
    with pytest.raises(CaptureKitError, match="holds campaign 'test' with other settings"):
        campaign(CampaignConfig(other, out, quiet=True))
    with pytest.raises(CaptureKitError, match="holds campaign"):
        campaign(CampaignConfig(write_campaign(tmp_path, runs=1), out, overrides=("noise.mean=1",)))


def _cli(args, **kw):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-m", "capturekit.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its own process group: nothing of it outlives the test
        **kw,
    )


def _wait_for_parts(out: Path, n: int, proc, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while len(finished_runs(out)) < n:
        if proc.poll() is not None:
            raise AssertionError(f"campaign ended early: {proc.communicate()}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError("no summary part appeared in time")
        time.sleep(0.05)


def _kill_group(proc) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def test_a_killed_dask_worker_loses_no_finished_run(tmp_path):
    pytest.importorskip("distributed")
    path = write_campaign(tmp_path, runs=10, duration=20.0)
    out = tmp_path / "out"
    args = [
        "campaign", str(path), "--out", str(out), "--executor", "dask", "--workers", "2", "-q",
        "--no-report",
    ]  # fmt: skip
    proc = _cli(args)
    try:
        _wait_for_parts(out, 1, proc)
        before = mtimes(out)
        victim = rows(out)[min(before)]["worker_pid"]
        os.kill(victim, signal.SIGKILL)  # a worker process of this campaign, mid-campaign
        _, stderr = proc.communicate(timeout=300)
    finally:
        _kill_group(proc)
    assert proc.returncode == 0, stderr
    after = rows(out)
    assert sorted(after) == list(range(10))
    assert all(r["status"] == "ok" for r in after.values()), stderr
    assert {i: m for i, m in mtimes(out).items() if i in before} == before
    assert any(r["worker_pid"] != victim for r in after.values())


def test_a_killed_campaign_resumes_where_it_stopped(tmp_path):
    path = write_campaign(tmp_path, runs=8, duration=20.0)
    out = tmp_path / "out"
    proc = _cli(["campaign", str(path), "--out", str(out), "-q", "--no-report"])
    try:
        _wait_for_parts(out, 2, proc)
    finally:
        _kill_group(proc)  # SIGKILL: no clean-up of any kind
    before = mtimes(out)
    assert 2 <= len(before) < 8
    result = campaign(CampaignConfig(path, out, quiet=True))
    assert (result.skipped, result.ran) == (len(before), 8 - len(before))
    assert {i: m for i, m in mtimes(out).items() if i in before} == before
    assert sorted(rows(out)) == list(range(8))
    assert result.ok == 8 - len(before)


def test_dart_and_egl_rendering_in_a_dask_worker(tmp_path):
    """The chaser calibrated by the calibrate stage (moderngl on EGL, OpenCV) and the
    mission (DART) in a spawned Dask worker process."""
    pytest.importorskip("distributed")
    pytest.importorskip("moderngl")
    path = write_campaign(tmp_path, runs=1, mission='chaser_calibration = "stage"')
    out = tmp_path / "out"
    result = campaign(CampaignConfig(path, out, None, Executor.DASK, 1, quiet=True, report=False))
    row = rows(out)[0]
    assert row["status"] == "ok", row.get("error_traceback")
    assert result.executor.probes[0]["pid"] == row["worker_pid"] != os.getpid()
    calib = json.loads((out / "runs" / "run-00000" / "calibration.json").read_text())
    assert calib["views"]["used"] >= 6
    assert calib["reprojection"]["left_rms_px"] < 0.2


@pytest.mark.slow
def test_32_runs_identical_on_local_and_dask_and_flat_worker_memory(tmp_path):
    pytest.importorskip("distributed")
    path = write_campaign(tmp_path, runs=32, duration=10.0)
    local = campaign(CampaignConfig(path, tmp_path / "local", quiet=True, report=False))
    dask = campaign(
        CampaignConfig(path, tmp_path / "dask", None, Executor.DASK, 2, quiet=True, report=False)
    )
    assert local.ok == dask.ok == 32
    a, b = rows(tmp_path / "local"), rows(tmp_path / "dask")
    assert all(not differences(a[i], b[i]) for i in range(32))
    # Memory: one Dask worker's RSS after each of 48 runs (the first few load libraries
    # and warm the allocator). A leak of 0.15 MB a run would be 7 MB over them; the run-to-run
    # scatter is about ±1.5 MB.
    path = write_campaign(tmp_path, runs=48, duration=10.0, name="memory.toml")
    one = tmp_path / "dask-1"
    campaign(CampaignConfig(path, one, None, Executor.DASK, 1, quiet=True, report=False))
    frame = pd.DataFrame(rows(one).values()).sort_values("worker_run_number")
    assert frame["worker"].nunique() == 1
    later = frame[frame["worker_run_number"] >= 4]
    slope = np.polyfit(later["worker_run_number"], later["worker_rss_mb"], 1)[0]
    rss = [round(v) for v in frame["worker_rss_mb"]]
    assert abs(slope) < 0.15, f"RSS grows by {slope:.3f} MB per run: {rss}"


def test_a_vision_campaign_summary_has_the_measurement_error(tmp_path):
    """Vision in the loop on the paper campaign, shortened: every run's summary has the
    measurement error that replay computed (count, RMS), as in its events.json."""
    import re

    text = (REPO / "pipelines" / "paper2010-campaign.toml").read_text()
    text = text.replace('scenario = "paper2010.toml"', f'scenario = "{PAPER}"')
    text = re.sub(r"^runs = \d+", "runs = 2", text, flags=re.M)
    text = re.sub(
        r"^overrides = \[.*\]",
        'overrides = ["simulation.duration_s=4.0", "closed_loop.duration_s=4.0"]',
        text,
        flags=re.M,
    )
    path = tmp_path / "vision.toml"
    path.write_text(text)
    out = tmp_path / "out"
    result = campaign(CampaignConfig(path, out, executor=Executor.LOCAL, quiet=True))
    assert result.ok == 2
    frame = read_summary(out)
    assert (frame["sensing"] == "vision").all()
    for column in (
        "measurement_error.count",
        "measurement_error.position_rms_m",
        "measurement_error.attitude_rms_deg",
    ):
        assert frame[column].notna().all(), column
    assert (frame["measurement_error.count"] >= 5).all()
    assert (frame["measurement_error.position_rms_m"] < 0.05).all()
    for _, row in frame.iterrows():
        events = json.loads(row["events_json"])
        assert events["measurement_error"]["count"] == row["measurement_error.count"]
    report = (out / "report.md").read_text()
    assert "measurement error, RMS (`measurement_error.position_rms_m`) | m | 2 |" in report
