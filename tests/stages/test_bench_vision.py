"""bench vision on a short run: tables written, figures in range."""

import csv

import pytest

from capturekit.stages.bench_vision import BenchVisionConfig, bench_vision

pytest.importorskip("moderngl")


def test_bench_vision_tables(run):
    sc, run_dir = run
    result = bench_vision(
        BenchVisionConfig(sc, run_dir, ("subpixel",), initial_seeds=4, quiet=True)
    )
    names = sorted(p.name for p in result.paths)
    assert names == ["initial.csv", "initial.md", "vision.csv", "vision.md"]
    assert [s.algorithm for s in result.recorded] == ["paper", "subpixel"]  # the baseline added
    best = result.recorded[1]
    assert best.ok == best.frames == 9
    assert best.errors["r2"].rms[:3].max() < 0.01
    assert best.ms_median < result.recorded[0].ms_median
    rows = list(csv.DictReader((run_dir / "bench" / "vision.csv").open()))
    assert rows[1]["algorithm"] == "subpixel" and float(rows[1]["r2_x_rms"]) < 0.01
    md = (run_dir / "bench" / "initial.md").read_text()
    assert "Eqs. 36–37" in md and "subpixel rms (4/4 ok)" in md
    assert len(result.initial) == 2 and result.initial[1].frames == 4


def test_bench_vision_sweep(run):
    """A small viewpoint sweep: rendered with the real renderer, per range bin, per algorithm."""
    sc, run_dir = run
    result = bench_vision(
        BenchVisionConfig(
            sc, run_dir, ("subpixel",), initial_seeds=0, quiet=True, sweep_viewpoints=12
        )
    )
    names = sorted(p.name for p in result.paths)
    assert "sweep.md" in names and "sweep.csv" in names
    algs = {b.algorithm for b in result.sweep}
    assert algs == {"paper", "subpixel"}
    for alg in algs:
        bins = [b for b in result.sweep if b.algorithm == alg]
        assert sum(b.viewpoints for b in bins) == 12
        assert all(b.wrong <= b.ok <= b.in_view <= b.viewpoints for b in bins)
    rows = list(csv.DictReader((run_dir / "bench" / "sweep.csv").open()))
    assert len(rows) == len(result.sweep)
    # The subpixel tracker sees something of what is in view.
    sub = [b for b in result.sweep if b.algorithm == "subpixel"]
    assert sum(b.ok for b in sub) >= 1
