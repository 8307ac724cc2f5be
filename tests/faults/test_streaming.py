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
