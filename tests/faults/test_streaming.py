"""Memory flat in mission length: the simulation streamed in blocks gives the same truth
as in one piece, and the stage writes the same content in row groups."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from tests.conftest import short


def test_streamed_blocks_equal_the_whole_run() -> None:
    pytest.importorskip("dartpy")
    from capturekit.sim.engine import Simulator

    sc = short(2.0)
    whole = Simulator(sc).run().truth.to_columns()
    blocks: list[dict[str, np.ndarray]] = []
    summary = Simulator(sc).run_streamed(lambda b: blocks.append(b.to_columns()), block_rows=150)
    assert [len(b["time"]) for b in blocks] == [150, 150, 101]
    assert summary.steps == 400 and summary.end_time_s == pytest.approx(2.0)
    for name, values in whole.items():
        np.testing.assert_array_equal(np.concatenate([b[name] for b in blocks]), values, name)


def test_stage_streams_row_groups_with_the_same_content(tmp_path, monkeypatch) -> None:
    pytest.importorskip("dartpy")
    from capturekit.io.parquet import content_sha256
    from capturekit.sim import engine
    from capturekit.stages.simulate import SimulateConfig, simulate

    sc = short(2.0)
    one = simulate(SimulateConfig(sc, tmp_path / "one", quiet=True))
    monkeypatch.setattr(engine, "STREAM_BLOCK_ROWS", 128)
    many = simulate(SimulateConfig(sc, tmp_path / "many", quiet=True))
    assert pq.ParquetFile(many.truth_path).num_row_groups == 4
    assert pq.ParquetFile(one.truth_path).num_row_groups == 1
    assert content_sha256(many.truth_path) == content_sha256(one.truth_path)
    bag = "truth/truth_0.mcap"  # the same messages in the same order: the same bytes
    assert (tmp_path / "many" / bag).read_bytes() == (tmp_path / "one" / bag).read_bytes()


@pytest.mark.slow
def test_peak_memory_is_flat_in_mission_length(tmp_path) -> None:
    """300 s against 600 s at 200 Hz (both longer than one streamed block of 32,768
    rows): the longer run's peak RSS within 15 % of the shorter's (before the truth was
    streamed, 600 s needed 2.4× the 75 s run's: 721 MB against 300 MB)."""
    pytest.importorskip("dartpy")
    from tests.faults.bench_rss import peak_rss_mb

    short_mb, _ = peak_rss_mb(300.0, tmp_path / "a")
    long_mb, _ = peak_rss_mb(600.0, tmp_path / "b")
    assert long_mb < 1.15 * short_mb


def test_vision_rows_read_a_row_group_at_a_time(tmp_path) -> None:
    """``read_truth_every`` gives the rows ``read_truth`` gives, every k-th, across row
    groups; a NaN in a later row group is named with its row in the whole table."""
    from capturekit.core.mission.truth import TruthTrajectory
    from capturekit.errors import ArtifactError
    from capturekit.io.parquet import TRUTH_SCHEMA, open_table, read_truth, read_truth_every

    specs = TruthTrajectory.column_specs()
    rng = np.random.default_rng(5)
    whole = {s.name: rng.normal(size=1000) for s in specs}
    whole["time"] = np.arange(1000) / 200.0
    path = tmp_path / "truth.parquet"
    with open_table(path, specs, TRUTH_SCHEMA, {"k": 1}) as table:
        for start in range(0, 1000, 333):  # row groups of 333, 333, 333 and 1 rows
            table.write({k: v[start : start + 333] for k, v in whole.items()})
    assert pq.ParquetFile(path).num_row_groups == 4
    ref, _ = read_truth(path)
    for step in (1, 50, 7):
        got, meta, n = read_truth_every(path, step)
        assert n == 1000 and meta == {"k": 1}
        for name, values in got.to_columns().items():
            np.testing.assert_array_equal(values, ref.to_columns()[name][::step], name)
    whole["joint_angle_3"][700] = np.nan
    bad = tmp_path / "bad.parquet"
    with open_table(bad, specs, TRUTH_SCHEMA) as table:
        for start in range(0, 1000, 333):
            table.write({k: v[start : start + 333] for k, v in whole.items()})
    with pytest.raises(ArtifactError, match="'joint_angle_3': not finite at row 700"):
        read_truth_every(bad, 50)


def test_render_reads_the_truth_by_row_groups_with_the_same_outputs(tmp_path, monkeypatch):
    """A truth of many row groups renders the images and frames of one of a single row
    group: the same frames.parquet content and the same images bag, byte for byte."""
    pytest.importorskip("dartpy")
    pytest.importorskip("moderngl")
    from capturekit.io.parquet import content_sha256
    from capturekit.sim import engine
    from capturekit.stages.render import RenderImagesConfig, render_images
    from capturekit.stages.simulate import SimulateConfig, simulate

    sc = short(2.0)
    simulate(SimulateConfig(sc, tmp_path / "one", quiet=True))
    monkeypatch.setattr(engine, "STREAM_BLOCK_ROWS", 60)  # not a multiple of 50 rows
    simulate(SimulateConfig(sc, tmp_path / "many", quiet=True))
    assert pq.ParquetFile(tmp_path / "many" / "truth.parquet").num_row_groups == 7
    for run in ("one", "many"):
        render_images(
            RenderImagesConfig(sc, tmp_path / run, quiet=True, workers=1, png_frames=(3,))
        )
    one, many = tmp_path / "one", tmp_path / "many"
    assert content_sha256(one / "frames.parquet") == content_sha256(many / "frames.parquet")
    for name in ("images/images_0.mcap", "png/frame00003_left_noisy.png"):
        assert (one / name).read_bytes() == (many / name).read_bytes(), name


def test_replay_streams_the_table_and_bag_of_the_whole_run(tmp_path, monkeypatch) -> None:
    """replay writes closed_loop.parquet and closed_loop.bag as the loop runs (blocks of
    128 control steps here): the same table content and the same bag, byte for byte, as
    the whole run tabulated and written at once after the loop (the stage before it
    streamed)."""
    pytest.importorskip("dartpy")
    from dataclasses import replace

    from capturekit.core.arm.capture import T_cap_from_grasp
    from capturekit.core.mission.tf_tree import tf_tree
    from capturekit.core.mission.truth import TruthTrajectory
    from capturekit.io.parquet import content_sha256, write_table
    from capturekit.io.rosbag_closed_loop import write_closed_loop_bag
    from capturekit.io.urdf import robot_descriptions
    from capturekit.sim import engine
    from capturekit.stages._replay_table import (
        closed_loop_columns,
        closed_loop_table,
        wrist_rows,
    )
    from capturekit.stages._replay_writer import _fused_covariance
    from capturekit.stages.replay import (
        ReplayConfig,
        Sensing,
        _build_loop,
        _table_meta,
        replay,
    )

    sc0 = short(1.0, "closed_loop.duration_s=3.0")
    config = ReplayConfig(sc0, tmp_path / "streamed", sensing=Sensing.TRUTH, quiet=True)
    monkeypatch.setattr(engine, "STREAM_BLOCK_ROWS", 128)  # 601 rows: 5 blocks
    streamed = replay(config).table_path
    assert pq.ParquetFile(streamed).num_row_groups == 5

    sc = replace(sc0, simulation=replace(sc0.simulation, duration_s=3.0))
    loop = _build_loop(config, sc, sc.capture.planner)
    cols = loop.sim.run().truth.to_columns()
    step_s = 1.0 / sc.simulation.control_rate_hz
    n_thr, hold = loop.gnc.thrusters.count, loop.sim.joint_hold.setpoint_rad.tolist()
    records = list(loop.gnc.records)
    ks = [round(rec.time_s / step_s) for rec in records]
    wrist = wrist_rows(
        loop.hooks.wrist.log() if loop.hooks is not None else None,
        np.array([rec.time_s for rec in records]),
        step_s,
    )
    specs = closed_loop_columns(n_thr)
    grasp = T_cap_from_grasp(sc.capture)
    table = closed_loop_table(records, cols, ks, n_thr, step_s * 1e3, hold, grasp, wrist)[0]
    whole = tmp_path / "whole.parquet"
    write_table(
        whole, table, specs, "capturekit.closed_loop/1", _table_meta(config, sc0, sc, loop.gnc)
    )
    assert content_sha256(whole) == content_sha256(streamed)
    sub = TruthTrajectory.from_columns({k: v[np.array(ks)] for k, v in cols.items()})
    write_closed_loop_bag(
        tmp_path / "closed_loop",
        sub,
        table,
        *tf_tree(sc, sub),
        vision_covariance=_fused_covariance(loop.gnc, records),
        gyro_variance_rad2_s2=loop.gyro.noise_variance_rad2_s2,
        epoch_ns=sc.simulation.epoch_ns,
        descriptions=robot_descriptions(sc),
    )
    bag = "closed_loop/closed_loop_0.mcap"
    assert (tmp_path / bag).read_bytes() == (tmp_path / "streamed" / bag).read_bytes()


@pytest.mark.slow
def test_peak_memory_of_the_stages_after_simulate_is_flat(tmp_path) -> None:
    """render, replay (``--sensing truth``) and report on missions of 300 s and 600 s at
    200 Hz (both longer than one streamed block): each stage's peak RSS on the longer
    within 15 % of the shorter's (``python -m tests.faults.bench_rss`` prints the table)."""
    pytest.importorskip("dartpy")
    pytest.importorskip("moderngl")
    from tests.faults.bench_rss import stage_peak_rss_mb

    peaks: dict[str, list[float]] = {}
    for duration_s in (300.0, 600.0):
        run = tmp_path / f"run{duration_s:g}"
        for stage in ("simulate", "render", "replay", "report"):
            own, _, _ = stage_peak_rss_mb(stage, duration_s, run)
            peaks.setdefault(stage, []).append(own)
    for stage, (short_mb, long_mb) in peaks.items():
        assert long_mb < 1.15 * short_mb, (stage, short_mb, long_mb)
