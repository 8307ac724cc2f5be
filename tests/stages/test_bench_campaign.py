"""``bench campaign``: the figures are measured, the executors agree, the file is written."""

from __future__ import annotations

import json

import pytest

from capturekit.stages.bench_campaign import BenchCampaignConfig, bench_campaign
from tests.stages.test_campaign import write_campaign


def test_bench_campaign_measures_both_clusters_and_checks_identity(tmp_path):
    pytest.importorskip("distributed")
    pytest.importorskip("dartpy")
    path = write_campaign(tmp_path, runs=4, duration=0.5)
    out = tmp_path / "bench.json"
    res = bench_campaign(BenchCampaignConfig(path, out, runs=4, workers=2, quiet=True, repeats=1))
    assert res.identical and res.failed_runs == 0
    assert res.dask_1_s > 0 and res.dask_k_s > 0 and res.local_s > 0
    assert res.speedup == pytest.approx(res.dask_1_s / res.dask_k_s)
    assert len(res.probes) == 2 and all(p["nthreads"] == 1 for p in res.probes)
    assert "speed-up over 1 worker" in res.markdown()
    data = json.loads(out.read_text())
    assert data["benchmark"] == "campaign" and data["runs"] == 4
    assert "distributed" in data["versions"]
