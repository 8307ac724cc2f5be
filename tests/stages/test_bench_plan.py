"""The planning benchmark plans its attempts with both searches and tabulates them (no
timing asserted: speed is read from the benchmark's ratio, never from a test)."""

from __future__ import annotations

import json

from capturekit.io.scenario_file import load_scenario


def test_bench_plan_times_both_searches_on_the_same_attempts(tmp_path):
    from capturekit.stages.bench_plan import BenchPlanConfig, bench_plan

    out = tmp_path / "bench" / "plan.json"
    r = bench_plan(BenchPlanConfig(load_scenario(), out, attempts=2, repeats=1, seed=7))
    data = json.loads(out.read_text())
    assert data["benchmark"] == "plan" and len(data["attempts"]) == 2
    assert data["all_same_plan"] is True and r.all_same
    for a in data["attempts"]:
        assert a["reference_s"] > 0 and a["screened_s"] > 0 and a["same_plan"] is True
    assert data["ratio"] == data["reference_mean_s"] / data["screened_mean_s"]
    md = r.markdown()
    assert "| mean |" in md and md.count("| yes |") == 3
    assert [a["name"] for a in data["attempts"]] == ["cpc #0", "separated #1"]
