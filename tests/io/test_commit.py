"""io.atomic's staged commits, recovery and the resource guard, without a stage."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from capturekit.errors import ArtifactError, ScenarioError
from capturekit.io.atomic import Staging, recover_run_folder
from capturekit.io.manifest import read_manifest, record_stage
from capturekit.io.verify import verify_inputs


def _stage(run: Path, text: str) -> Staging:
    st = Staging(run, "calibrate")
    st.path("calibration.json").write_text(text)
    return st


def test_commit_moves_outputs_and_manifest_together(tmp_path: Path) -> None:
    st = _stage(tmp_path, "{}")
    record_stage(
        tmp_path,
        "calibrate",
        scenario_name="s",
        scenario_sha256="x",
        seed=1,
        wall_time_s=0.0,
        artifacts=["calibration.json"],
        staging=st,
    )
    assert (tmp_path / "calibration.json").read_text() == "{}"
    assert "calibration.json" in read_manifest(tmp_path)["stages"]["calibrate"]["artifacts"]
    assert not st.dir.exists()
    verify_inputs(tmp_path, ["calibration.json"], "measure")
    (tmp_path / "calibration.json").write_text("{ }")
    with pytest.raises(ArtifactError, match="written by stage calibrate"):
        verify_inputs(tmp_path, ["calibration.json"], "measure")


def test_recovery_rolls_back_without_journal_and_spares_live_writers(tmp_path: Path) -> None:
    dead = tmp_path / ".staging-render-999999999-0123abcd"
    (dead / "out").mkdir(parents=True)
    live = _stage(tmp_path, "{}")  # this process: alive
    tmp = tmp_path / ".truth.parquet.tmp-999999999-89abcdef"
    tmp.write_bytes(b"partial")
    assert sorted(recover_run_folder(tmp_path)) == sorted([dead, tmp])
    assert live.dir.exists() and not dead.exists() and not tmp.exists()


def test_recovery_rolls_forward_with_journal(tmp_path: Path) -> None:
    (tmp_path / "calibration.json").write_text("old")
    dead = tmp_path / ".staging-calibrate-999999999-0123abcd"
    (dead / "out").mkdir(parents=True)
    (dead / "out" / "calibration.json").write_text("new")
    journal = {"stage": "calibrate", "names": ["calibration.json"], "manifest": "manifest.json"}
    journal["manifest_text"] = json.dumps({"stages": {}})
    (dead / "journal.json").write_text(json.dumps(journal))
    recover_run_folder(tmp_path)
    assert (tmp_path / "calibration.json").read_text() == "new"
    assert json.loads((tmp_path / "manifest.json").read_text()) == {"stages": {}}
    assert not dead.exists()


def test_resource_guard_refuses_absurd_step_counts() -> None:
    pytest.importorskip("dartpy")
    from capturekit.sim.resources import check_resources

    check_resources(720_000, available=23 * 10**9)  # 3600 s at 200 Hz: fits
    with pytest.raises(ScenarioError, match="simulation.duration_s × simulation.control_rate"):
        check_resources(18_000_000, available=23 * 10**9)  # 3600 s at 5000 Hz


def test_simulate_guards_size_memory_by_block_and_disk_by_run(tmp_path, monkeypatch) -> None:
    """simulate streams: 3600 s at 5000 Hz needs one block of memory, but 30 GB of disk."""
    pytest.importorskip("dartpy")
    import shutil
    from collections import namedtuple

    from capturekit.sim import resources
    from capturekit.stages import simulate as stage

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda _p: usage(10**12, 0, 20 * 10**9))
    with pytest.raises(ScenarioError, match=r"18,000,000 control steps write about 30\.6 GB"):
        stage.check_disk(tmp_path, 18_000_000)
    monkeypatch.setattr(shutil, "disk_usage", lambda _p: usage(10**12, 0, 40 * 10**9))
    stage.check_disk(tmp_path, 18_000_000)
    monkeypatch.setattr(resources, "available_memory_bytes", lambda: 2 * 10**9)
    stage.check_run_fits(tmp_path, 18_000_000)  # one block of rows: fits in 2 GB
    with pytest.raises(ScenarioError, match="need about"):
        resources.check_resources(18_000_000)  # the unstreamed run would not
