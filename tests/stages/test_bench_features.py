"""``capturekit bench features``: a small run writes its tables; a scenario without a
measurable feature is one clear error."""

import csv
import json

import pytest

from capturekit.errors import ScenarioError
from capturekit.io import catalog
from capturekit.io.scenario_file import load_scenario
from capturekit.stages.bench_features import BenchFeaturesConfig, bench_features
from tests.conftest import REPO

pytest.importorskip("moderngl")


def test_a_small_bench_writes_json_markdown_and_csv(tmp_path):
    sc = load_scenario(REPO / "pipelines" / "paf-ring.toml")
    out = tmp_path / catalog.BENCH_FEATURES_JSON.path
    # The scenario's bus has its body_contour too (a study of its own): the ring's alone here.
    result = bench_features(
        BenchFeaturesConfig(
            sc, out, algorithms=("ring",), per_bin=1, track_sequences=1, track_frames=2
        )
    )
    (study,) = result.scores
    assert (study.feature, study.kind, study.algorithm) == ("paf", "paf_ring", "ring")
    assert [b.viewpoints for b in study.bins] == [1] * 5
    assert [t.frames for t in study.tracked] == [2] * 5
    assert result.baseline_ms > 0.0
    assert sum(b.ok for b in study.bins) >= 2  # the images are the ring's, not blank
    payload = json.loads(out.read_text())
    assert payload["benchmark"] == "features" and payload["scores"][0]["algorithm"] == "ring"
    md = (tmp_path / catalog.BENCH_FEATURES_MD.path).read_text()
    assert "## paf (paf_ring), `ring`" in md and "| range (m) | 1.5–2 | 2–3 |" in md
    rows = list(csv.DictReader((tmp_path / catalog.BENCH_FEATURES_CSV.path).open()))
    assert len(rows) == 5 and rows[0]["feature"] == "paf" and rows[0]["algorithm"] == "ring"


def test_every_measured_feature_is_paired_with_its_algorithms(tmp_path):
    from capturekit.stages.bench_features import _pairs

    sc = load_scenario(REPO / "pipelines" / "paf-ring.toml")
    pairs = [(f.name, name) for f, name in _pairs(BenchFeaturesConfig(sc, tmp_path / "f.json"))]
    assert ("paf", "ring") in pairs and ("body_contour", "body_contour") in pairs


def test_a_scenario_without_a_measured_feature_is_refused(tmp_path, paper):
    with pytest.raises(ScenarioError, match=r"^scenario paper2010: no feature algorithm measures"):
        bench_features(BenchFeaturesConfig(paper, tmp_path / "f.json"))
    sc = load_scenario(REPO / "pipelines" / "paf-ring.toml")
    with pytest.raises(ScenarioError, match=r"^--algorithm nope: not a feature algorithm"):
        bench_features(BenchFeaturesConfig(sc, tmp_path / "f.json", algorithms=("nope",)))
