"""capturekit run: stages in order, skipped when up to date, robust to a kill."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from capturekit.errors import ScenarioError
from capturekit.io.manifest import read_manifest, sha256_file
from capturekit.stages.run import STAGES, MissionConfig, run_mission, vision_frames
from tests.conftest import short

pytest.importorskip("moderngl")
pytest.importorskip("dartpy")


def ran(result):
    return [o.name for o in result.outcomes if o.ran]


def test_the_mission_runs_every_stage_and_records_its_inputs(mission_run):
    config, result = mission_run
    assert [o.name for o in result.outcomes] == [s.name for s in STAGES]
    assert all(o.ran and o.reason == "not run yet" for o in result.outcomes)
    manifest = read_manifest(config.run_dir)
    for stage in STAGES:
        entry = manifest["stages"][stage.name]
        inputs = entry["inputs"]
        assert inputs["scenario_sha256"] == config.scenario.digest()
        for name in stage.inputs:
            recorded = {
                k: v
                for k, v in inputs["artifacts"].items()
                if k == name or k.startswith(f"{name}/")
            }
            assert recorded and all(
                v == sha256_file(config.run_dir / k) for k, v in recorded.items()
            )
    assert manifest["stages"]["render"]["inputs"]["options"] == {
        "png_frames": [0]
    }  # 100, 200 out of range
    assert manifest["stages"]["measure"]["inputs"]["options"] == {"algorithm": "subpixel"}
    assert result.report_path.exists()


def test_every_recorded_artifact_is_a_declared_output(mission_run):
    config, _ = mission_run
    manifest = read_manifest(config.run_dir)
    for stage in STAGES:
        declared = (*stage.outputs, *stage.optional_outputs)
        for name in manifest["stages"][stage.name]["artifacts"]:
            assert any(name == d or name.startswith(f"{d}/") for d in declared), name
    assert (
        not (config.run_dir / "bench" / "initial.md").exists()
        or "bench/initial.md" in (manifest["stages"]["bench_vision"]["artifacts"])
    )


def test_a_second_run_is_up_to_date_and_touches_nothing(mission_copy):
    before = {p: p.stat().st_mtime_ns for p in mission_copy.run_dir.rglob("*") if p.is_file()}
    result = run_mission(mission_copy)
    assert ran(result) == []
    assert all(o.reason == "up to date" for o in result.outcomes)
    after = {p: p.stat().st_mtime_ns for p in mission_copy.run_dir.rglob("*") if p.is_file()}
    assert after == before


def test_a_damaged_output_reruns_its_stage_and_nothing_downstream(mission_copy):
    run = mission_copy.run_dir
    good = sha256_file(run / "frames.parquet")
    (run / "frames.parquet").write_bytes(b"damaged")
    result = run_mission(mission_copy)
    assert ran(result) == ["render"]
    assert next(o for o in result.outcomes if o.ran).reason == "frames.parquet changed"
    # Rendering is deterministic: the same bytes again, so measure and the rest stay valid.
    assert sha256_file(run / "frames.parquet") == good


def test_an_option_reruns_the_stages_that_depend_on_it(mission_copy):
    result = run_mission(replace(mission_copy, algorithm="paper"))
    assert ran(result) == ["measure", "replay", "report"]
    assert result.outcomes[3].reason == "options changed"
    assert read_manifest(mission_copy.run_dir)["stages"]["measure"]["algorithm"] == "paper"


def test_force_and_a_subset_of_stages(mission_copy):
    result = run_mission(replace(mission_copy, force=True, stages=("render",)))
    assert [(o.name, o.ran, o.reason) for o in result.outcomes] == [("render", True, "forced")]
    with pytest.raises(ScenarioError, match="stage 'nope': unknown"):
        run_mission(replace(mission_copy, stages=("nope",)))


def test_vision_frames_matches_the_render_stage(mission_run, tmp_path):
    """The count run plans PNG frames with is what render wrote: rows, bag pairs, times."""
    import pandas as pd
    from rosbags.rosbag2 import Reader

    from capturekit.core.mission.vision_frames import vision_rows, vision_step
    from capturekit.io.parquet import read_truth_every
    from capturekit.io.rosbag import STEREO_TOPICS
    from capturekit.stages.simulate import SimulateConfig, simulate

    config, _ = mission_run
    frames = pd.read_parquet(config.run_dir / "frames.parquet")
    n = vision_frames(config.scenario)
    assert n == len(frames)
    rate = config.scenario.vision.rate_hz
    assert frames["time"].to_numpy() == pytest.approx(np.arange(n) / rate, abs=1e-9)
    with Reader(config.run_dir / "images") as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    for image_topic, _info in STEREO_TOPICS.values():
        assert counts[image_topic] == n
    # A duration off the vision grid: render's rows of that truth (it reads every
    # vision_step-th row), without rendering.
    sc = short(1.3)
    result = simulate(SimulateConfig(sc, tmp_path / "off_grid", quiet=True))
    rendered, _, _ = read_truth_every(result.truth_path, vision_step(sc))
    assert vision_frames(sc) == rendered.n_rows == vision_rows(sc, result.truth).size


def test_same_scenario_and_seed_give_the_same_parquet_content(mission_run, tmp_path):
    config, _ = mission_run
    again = MissionConfig(
        config.scenario,
        tmp_path / "again",
        quiet=True,
        workers=1,
        stages=("simulate", "calibrate", "render", "measure"),
    )
    run_mission(again)
    a, b = read_manifest(config.run_dir), read_manifest(again.run_dir)
    tables = ("truth.parquet", "frames.parquet", "measurements.parquet")
    for stage in ("simulate", "render", "measure"):
        for name, info in a["stages"][stage]["artifacts"].items():
            if name in tables:
                other = b["stages"][stage]["artifacts"][name]
                assert info["content_sha256"] == other["content_sha256"], name
    # Truth and frames have no timing columns: identical files.
    for name in ("truth.parquet", "frames.parquet", "calibration.json"):
        assert sha256_file(config.run_dir / name) == sha256_file(again.run_dir / name), name


def _cli(args):
    return [sys.executable, "-m", "capturekit.cli", *args]


def test_a_stage_killed_part_way_leaves_the_artifacts_and_the_next_run_completes(mission_copy):
    run = mission_copy.run_dir
    before = read_manifest(run)
    old_bag = {
        k: v["sha256"]
        for k, v in before["stages"]["render"]["artifacts"].items()
        if k.startswith("images/")
    }
    # Another exposure: every stage is out of date; kill the run while it renders.
    change = [
        "--set",
        "simulation.duration_s=2",
        "--set",
        "closed_loop.duration_s=3.0",
        "--set",
        "closed_loop.render_workers=1",
        "--set",
        "render.exposure=0.95",
    ]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen(
        _cli(["run", "-q", "--run", str(run), *change]),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
        start_new_session=True,  # its render workers are in its process group
    )
    try:
        deadline = time.monotonic() + 120
        while not list(run.glob(".staging-render-*/out/.images.tmp-*")):
            assert proc.poll() is None, "the run ended before rendering started"
            assert time.monotonic() < deadline
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    # The previous images are intact, every recorded artifact matches its checksum.
    manifest = read_manifest(run)
    assert {k: sha256_file(run / k) for k in old_bag} == old_bag
    for stage, entry in manifest["stages"].items():
        for name, info in entry["artifacts"].items():
            assert sha256_file(run / name) == info["sha256"], (stage, name)
    assert list(run.glob(".staging-render-*"))  # the killed writer's staging folder
    # The next run cleans up and completes: simulate and calibrate had finished.
    from capturekit.io.scenario_file import load_scenario

    scenario = load_scenario(None, change[1::2])
    result = run_mission(replace(mission_copy, scenario=scenario))
    assert [o.name for o in result.outcomes if not o.ran] == ["simulate", "calibrate"]
    assert ran(result) == ["render", "measure", "replay", "pictures", "bench_vision", "report"]
    assert any(p.name.startswith(".staging-render-") for p in result.recovered)
    assert not list(run.rglob(".*.tmp-*")) and not list(run.glob(".staging-*"))
    final = read_manifest(run)
    assert final["scenario_sha256"] == scenario.digest()
    assert all(
        final["stages"][s.name]["inputs"]["scenario_sha256"] == scenario.digest() for s in STAGES
    )
    assert ran(run_mission(replace(mission_copy, scenario=scenario))) == []
    json.loads((run / "manifest.json").read_text())
