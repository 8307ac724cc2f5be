"""The closed-loop benchmark runs its four cases and tabulates them (no timing asserted)."""

from __future__ import annotations

import json

import pytest

from tests.conftest import short

pytest.importorskip("dartpy")
pytest.importorskip("moderngl")


def test_bench_replay_tables(tmp_path):
    from capturekit.stages.bench_replay import BenchReplayConfig, bench_replay

    sc = short(1.0, "closed_loop.duration_s=1.5", "closed_loop.render_workers=1")
    out = tmp_path / "bench" / "replay.json"
    r = bench_replay(BenchReplayConfig(sc, out, quiet=True))
    data = json.loads(out.read_text())
    assert data["benchmark"] == "replay" and data["simulated_s"] == 1.5
    for key in ("truth_loop_realtime", "ideal_sensing_realtime", "vision_realtime"):
        assert data[key] > 0
    for case in ("ideal_sensing", "vision"):
        speed = data[case]
        assert speed["stage"] > 0 and speed["loop"] >= speed["stage"]
        assert speed["approach"] is None  # 1.5 s: the desired pose is far
    assert data["vision"]["stage"] == data["vision_realtime"]
    assert 0 <= data["vision"]["vision_wait_s"] < data["vision"]["loop_wall_s"]
    assert data["ideal_sensing"]["vision_wait_s"] is None
    assert data["vision"]["vision_start_wait_s"] >= 0
    assert data["events_compensated"]["latency_compensation"] is True
    assert data["events_uncompensated"]["latency_compensation"] is False
    # In one process: with the tracker's regions and whole pairs, the same table.
    assert data["in_process_tables_equal"] is True
    assert 0 < data["rendered_share"] < 1
    for case in ("in_process_regions", "in_process_whole"):
        assert data[case]["stage"] > 0 and data[case]["vision_start_wait_s"] == 0.0
    md = out.with_suffix(".md").read_text()
    assert md.strip() == r.markdown().strip()
    assert "ratio to baseline" in md and "| desired pose reached" in md
    assert "approach alone, loop | — |" in md and "waited" in md
    assert "regions rendered: loop" in md and "the same bit for bit" in md
    assert md.count("\n|") >= 4 + 13 + 4
