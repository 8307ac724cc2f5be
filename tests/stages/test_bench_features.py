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
    # The scenario names each study (several scenarios share one table: --all-features).
    assert "## paf-ring: paf (paf_ring), `ring`" in md and "| range (m) | 1.5–2 | 2–3 |" in md
    assert "## At the typical range" in md and "| paf-ring: paf, `ring` | 3–4 |" in md
    rows = list(csv.DictReader((tmp_path / catalog.BENCH_FEATURES_CSV.path).open()))
    assert len(rows) == 5 and rows[0]["feature"] == "paf" and rows[0]["algorithm"] == "ring"
    assert rows[0]["scenario"] == "paf-ring"
    figure = tmp_path / catalog.BENCH_FEATURES_FIGURES.path / "range.png"
    assert figure in result.paths and figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_all_features_benchmarks_every_feature_scenario(tmp_path):
    """--all-features: the paper's scenario has no measured feature, the shipped feature
    scenarios do; one table for them all, each study named by its scenario."""
    paper = load_scenario()
    out = tmp_path / catalog.BENCH_FEATURES_JSON.path
    result = bench_features(
        BenchFeaturesConfig(
            paper, out, per_bin=1, track_sequences=1, track_frames=2, all_features=True
        )
    )
    studies = {(s.scenario, s.feature, s.algorithm) for s in result.scores}
    assert ("paf-ring", "paf", "ring") in studies
    assert ("nozzle", "apogee_nozzle", "nozzle") in studies
    assert result.scenario.startswith("paper2010, paf-ring, nozzle")


def test_every_measured_feature_is_paired_with_its_algorithms(tmp_path):
    from capturekit.stages.bench_features import _pairs

    sc = load_scenario(REPO / "pipelines" / "paf-ring.toml")
    config = BenchFeaturesConfig(sc, tmp_path / "f.json")
    pairs = [(f.name, name) for _, f, name in _pairs(config, [sc])]
    assert ("paf", "ring") in pairs and ("body_contour", "body_contour") in pairs


def test_a_scenario_without_a_measured_feature_is_refused(tmp_path, paper):
    with pytest.raises(ScenarioError, match=r"^scenario paper2010: no feature algorithm measures"):
        bench_features(BenchFeaturesConfig(paper, tmp_path / "f.json"))
    sc = load_scenario(REPO / "pipelines" / "paf-ring.toml")
    with pytest.raises(ScenarioError, match=r"^--algorithm nope: not a feature algorithm"):
        bench_features(BenchFeaturesConfig(sc, tmp_path / "f.json", algorithms=("nope",)))
