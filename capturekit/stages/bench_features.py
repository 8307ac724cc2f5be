"""``capturekit bench features``: the feature algorithms on rendered viewpoints of their
features, per range bin, and their speed against a baseline measured in the same run.

For each feature of the scenario that a registered feature algorithm measures
(``vision.features``), ``per_bin`` seeded viewpoints per range bin (``vision.features.views``:
range, direction in the field of view, tilt of the feature's axis, roll, the Sun, the noise)
are rendered once and measured from scratch (detection included); the first
``track_sequences`` viewpoints of each bin also start a short sequence of ``track_frames``
frames in slow relative motion, measured by one algorithm instance (tracking). The
baseline: ``subpixel``, the support's tracked algorithm, on the paper's initial stereo pair,
in the same process, one call after each tracked frame (the same load for both). Speeds are
for one core (OpenCV on one thread). Results: JSON at ``out``, Markdown and CSV beside it
(the catalog's ``bench features`` artifacts).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.feature_measurement import FeatureMeasurement
from capturekit.core.camera.noise import add_noise, frame_rng
from capturekit.core.config.features import FeatureConfig
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import SceneState
from capturekit.core.spatial.frames import FloatArray, transform
from capturekit.errors import ScenarioError
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
from capturekit.io.manifest import machine, versions
from capturekit.vision.features.views import (
    FeatureBinScore,
    FeatureViewConfig,
    FeatureViewpoint,
    feature_error,
    sample_views,
    score_views,
    view_info,
    view_scenario,
    view_scene,
)
from capturekit.vision.interface import FrameInfo

log = logging.getLogger(__name__)

STEREO = ("base_left", "base_right")


FEATURE_SCENARIOS = ("paf-ring.toml", "nozzle.toml", "boom.toml")
"""The shipped scenarios of the feature kinds (``pipelines/``): ``--all-features``."""
TYPICAL_RANGE_M = {"paf_ring": 3.0, "nozzle": 2.5, "boom": 2.0}
"""The range the summary quotes each kind at (other kinds: the first bin's)."""


@dataclass(frozen=True)
class BenchFeaturesConfig:
    scenario: Scenario
    out: Path  # the JSON result; the Markdown and CSV tables and the figure beside it
    algorithms: tuple[str, ...] = ()  # default: every one that measures a feature here
    per_bin: int = 20
    seed: int = 2010
    track_sequences: int = 2  # per range bin
    track_frames: int = 12
    quiet: bool = False
    all_features: bool = False  # the shipped feature scenarios too (FEATURE_SCENARIOS)
    range_bins_m: tuple[float, ...] = ()  # default: the views' (1.5–6 m)


@dataclass(frozen=True)
class TrackScore:
    """One algorithm on the tracked sequences of one range bin."""

    algorithm: str
    feature: str
    range_lo_m: float
    range_hi_m: float
    frames: int
    ok: int
    position_rms_mm: float
    axis_rms_deg: float
    ms_median: float  # per stereo pair, the frames after each sequence's first
    baseline_ms: float  # the baseline's median, timed between those frames
    ratio: float  # the median of each frame's time over the baseline's call right after it

    @property
    def pairs_per_s(self) -> float:
        return 1000.0 / self.ms_median if self.ms_median > 0 else float("nan")


@dataclass(frozen=True)
class FeatureScores:
    scenario: str
    feature: str
    kind: str
    algorithm: str
    bins: list[FeatureBinScore]
    tracked: list[TrackScore]


@dataclass(frozen=True)
class BenchFeaturesResult:
    machine: str
    scenario: str
    per_bin: int
    seed: int
    baseline_ms: float  # subpixel, tracked, on the paper's initial pair (median of all ticks)
    scores: list[FeatureScores] = field(default_factory=list)
    paths: list[Path] = field(default_factory=list)

    def markdown(self) -> str:
        from capturekit.stages._bench_features_table import markdown

        return markdown(self)

    def csv(self) -> str:
        buf = io.StringIO()
        rows = [
            {"scenario": s.scenario, "feature": s.feature, "kind": s.kind, **asdict(b)}
            for s in self.scores
            for b in s.bins
        ]
        if rows:
            writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        return buf.getvalue()


def _scenarios(config: BenchFeaturesConfig) -> list[Scenario]:
    """The scenario, and with ``all_features`` the shipped feature scenarios not yet in."""
    out = [config.scenario]
    if config.all_features:
        from capturekit.io.resources import PackagedFolder, packaged_file
        from capturekit.io.scenario_file import load_scenario

        for name in FEATURE_SCENARIOS:
            sc = load_scenario(packaged_file(PackagedFolder.PIPELINES, name))
            if all(sc.scenario.name != o.scenario.name for o in out):
                out.append(sc)
    return out


def _pairs(
    config: BenchFeaturesConfig, scenarios: list[Scenario]
) -> list[tuple[Scenario, FeatureConfig, str]]:
    from capturekit.vision.features.interface import algorithms_for, get_feature_algorithm

    for name in config.algorithms:
        get_feature_algorithm(name)  # an unknown name is one line naming the known ones
    pairs = [
        (sc, f, name)
        for sc in scenarios
        for f in sc.target.features
        for name in algorithms_for(f.kind)
        if not config.algorithms or name in config.algorithms
    ]
    if not pairs:
        kinds = sorted({f.kind for sc in scenarios for f in sc.target.features})
        names = ", ".join(sc.scenario.name for sc in scenarios)
        raise ScenarioError(
            f"scenario {names}: no feature algorithm measures its "
            f"features ({', '.join(kinds)}); e.g. --scenario pipelines/paf-ring.toml"
        )
    return pairs


class _Images:
    """One renderer for every viewpoint (the Sun a uniform), the scenario's noise scaled."""

    def __init__(self, sc: Scenario):
        from capturekit.render.renderer import Renderer

        self.sc = sc
        self.renderer = Renderer(sc)

    def pair(
        self, state: SceneState, vp: FeatureViewpoint, seed: int, frame: int
    ) -> list[np.ndarray]:
        self.renderer.set_sun_direction(vp.sun_direction_o2)
        noise = view_scenario(self.sc, vp).noise
        return [
            add_noise(self.renderer.render_state(state, cam), noise, frame_rng(seed, frame, c))
            for c, cam in enumerate(STEREO)
        ]

    def release(self) -> None:
        self.renderer.release()


def _timed(
    alg: object, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
) -> tuple[FeatureMeasurement, float]:
    t0 = time.perf_counter()
    m = alg.measure(left, right, info)  # type: ignore[attr-defined]
    return m, (time.perf_counter() - t0) * 1e3


def _moving(
    vp: FeatureViewpoint, T_body_from_feature: FloatArray, k: int, rng_seed: int
) -> tuple[FloatArray, FloatArray]:
    """Frame k of a sequence from ``vp``: 10 mm and 0.25° per frame (4 Hz: 40 mm/s, 1°/s)
    along a seeded direction and about a seeded axis; (T_r1_from_feature, T_o2_from_target)."""
    rng = np.random.default_rng(np.random.SeedSequence([rng_seed, vp.index, 23]))
    v, w = rng.normal(size=3), rng.normal(size=3)
    v *= 0.010 / np.linalg.norm(v)
    w *= np.radians(0.25) / np.linalg.norm(w)
    dT = transform(Rotation.from_rotvec(k * w).as_matrix(), k * v)
    T_r1_from_feature = vp.T_r1_from_feature @ dT
    T_o2_from_target = (
        vp.T_o2_from_target @ T_body_from_feature @ dT @ np.linalg.inv(T_body_from_feature)
    )
    return T_r1_from_feature, T_o2_from_target


def _study(
    config: BenchFeaturesConfig,
    images: _Images,
    feature: FeatureConfig,
    name: str,
    baseline: _Baseline,
) -> FeatureScores:  # images.sc: the scenario
    """One (feature, algorithm): every viewpoint from scratch, then the tracked sequences.
    Each set of images is rendered before it is measured: the timings are the algorithm's
    alone, not those of a machine still busy with the rendering."""
    from capturekit.vision.features.interface import feature_context, get_feature_algorithm

    sc = images.sc
    factory = get_feature_algorithm(name)
    ctx = feature_context(sc, true_calibration(sc), feature.name)
    view_cfg = FeatureViewConfig(per_bin=config.per_bin, seed=config.seed)
    if config.range_bins_m:
        view_cfg = replace(view_cfg, range_bins_m=config.range_bins_m)
    first, views = sample_views(sc, feature, view_cfg)
    pairs = [
        images.pair(view_scene(first, vp), vp, config.seed + 3_000_017, vp.index) for vp in views
    ]
    results, ms = [], []
    for (left, right), vp in zip(pairs, views, strict=True):
        m, t = _timed(factory(ctx), left, right, view_info(sc, first, vp))
        results.append(m)
        ms.append(t)
    del pairs
    bins = score_views(name, views, results, ms, view_cfg.range_bins_m, feature.kind)
    tracked = []
    for b in bins:
        in_bin = [v for v in views if b.range_lo_m <= v.range_m < b.range_hi_m]
        seqs = [
            _sequence(config, images, first, vp, ctx.T_body_from_feature)
            for vp in in_bin[: config.track_sequences]
        ]
        infos = [view_info(sc, first, vp) for vp in in_bin[: config.track_sequences]]
        make = lambda: factory(ctx)  # noqa: E731
        tracked.append(_tracked(b, feature.name, seqs, make, baseline, infos))
    return FeatureScores(sc.scenario.name, feature.name, feature.kind, name, bins, tracked)


def _sequence(
    config: BenchFeaturesConfig,
    images: _Images,
    first: SceneState,
    vp: FeatureViewpoint,
    T_body_from_feature: FloatArray,
) -> list[tuple[FloatArray, list[np.ndarray]]]:
    """The frames of a tracked sequence from ``vp``: (true Σ_F, stereo pair) each."""
    from dataclasses import replace

    out = []
    for k in range(config.track_frames):
        T_f, T_t = _moving(vp, T_body_from_feature, k, config.seed)
        step = replace(vp, T_r1_from_feature=T_f, T_o2_from_target=T_t)
        state = view_scene(first, step)
        out.append((T_f, images.pair(state, vp, config.seed + 5_000_011 + vp.index, k)))
    return out


def _tracked(
    b: FeatureBinScore,
    feature: str,
    seqs: list[list[tuple[FloatArray, list[np.ndarray]]]],
    make: Callable[[], object],
    baseline: _Baseline,
    infos: list[FrameInfo] | None = None,
) -> TrackScore:
    """One algorithm instance per sequence; a baseline call after each tracked frame."""
    errs, times, base, n, ok = [], [], [], 0, 0
    for j, seq in enumerate(seqs):
        alg = make()
        info = infos[j] if infos else None
        for k, (T_f, (left, right)) in enumerate(seq):
            m, t = _timed(alg, left, right, info)
            n += 1
            if k > 0:
                times.append(t)
                base.append(baseline.tick())
            if m.ok:
                ok += 1
                errs.append(feature_error(m, T_f))
    e = np.array(errs) if errs else np.full((1, 6), np.nan)
    nan = float("nan")
    return TrackScore(
        b.algorithm,
        feature,
        b.range_lo_m,
        b.range_hi_m,
        n,
        ok,
        float(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1)))) * 1e3,
        float(np.degrees(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1))))),
        float(np.median(times)) if times else nan,
        float(np.median(base)) if base else nan,
        float(np.median(np.divide(times, base))) if times else nan,
    )


class _Baseline:
    """``subpixel`` tracking the support on the paper's initial pair (noise drawn anew each
    time): one tracked measurement per ``tick``, interleaved with the feature algorithm's
    tracked frames, so that both are timed under the same load."""

    def __init__(self, noise_draws: int = 8) -> None:
        from capturekit.core.mission.scene import initial_state
        from capturekit.io.scenario_file import load_scenario
        from capturekit.render.renderer import Renderer
        from capturekit.vision.algorithms import get_algorithm
        from capturekit.vision.context import frame_info, vision_context

        paper = load_scenario()
        state = initial_state(paper)
        renderer = Renderer(paper)
        clean = [renderer.render_state(state, cam) for cam in STEREO]
        renderer.release()
        self.pairs = [
            [
                add_noise(img, paper.noise, frame_rng(paper.seed + 7, k, c))
                for c, img in enumerate(clean)
            ]
            for k in range(noise_draws)
        ]
        self.alg = get_algorithm("subpixel")(vision_context(paper, true_calibration(paper), state))
        self.info = frame_info(paper, state)
        left, right = self.pairs[0]
        self.alg.measure(left, right, self.info)  # its first detection: not timed
        self.ms: list[float] = []

    def tick(self) -> float:
        left, right = self.pairs[len(self.ms) % len(self.pairs)]
        t0 = time.perf_counter()
        self.alg.measure(left, right, self.info)
        self.ms.append((time.perf_counter() - t0) * 1e3)
        return self.ms[-1]


def bench_features(config: BenchFeaturesConfig) -> BenchFeaturesResult:
    """Every (scenario, feature, algorithm) on its viewpoints; results written."""
    import cv2

    scenarios = _scenarios(config)
    pairs = _pairs(config, scenarios)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # speed is quoted for one core
    t0 = time.perf_counter()
    baseline = _Baseline()  # its renderer released before the features' ones are made
    scores: list[FeatureScores] = []
    try:
        for sc in scenarios:
            todo = [(f, name) for s, f, name in pairs if s is sc]
            if not todo:
                continue
            images = _Images(sc)
            try:
                scores += [_study(config, images, f, name, baseline) for f, name in todo]
            finally:
                images.release()
    finally:
        cv2.setNumThreads(threads)
    log.info("bench features: %d studies in %.1f s", len(scores), time.perf_counter() - t0)
    return _write(config, scenarios, scores, baseline)


def _write(
    config: BenchFeaturesConfig,
    scenarios: list[Scenario],
    scores: list[FeatureScores],
    baseline: _Baseline,
) -> BenchFeaturesResult:
    """The JSON, the Markdown and CSV tables and the figure, beside ``config.out``."""
    from capturekit.io import catalog
    from capturekit.report.feature_figures import range_figure

    out = config.out
    figure = out.parent / catalog.BENCH_FEATURES_FIGURES.path / "range.png"
    paths = [out, out.with_suffix(".md"), out.with_suffix(".csv"), figure]
    result = BenchFeaturesResult(
        machine(),
        ", ".join(sc.scenario.name for sc in scenarios),
        config.per_bin,
        config.seed,
        float(np.median(baseline.ms)),
        scores,
        paths,
    )
    ensure_run_folder(out.parent)
    payload = {"benchmark": "features", **asdict(result), "versions": versions()}
    payload["paths"] = [str(p) for p in paths]
    atomic_write_bytes(out, (json.dumps(payload, indent=2, default=float) + "\n").encode())
    atomic_write_bytes(paths[1], (result.markdown() + "\n").encode())
    atomic_write_bytes(paths[2], result.csv().encode())
    figure.parent.mkdir(parents=True, exist_ok=True)
    range_figure(
        [
            (
                f"{s.scenario}: {s.feature}, {s.algorithm}",
                [
                    (
                        0.5 * (b.range_lo_m + b.range_hi_m),
                        b.recognition,
                        b.wrong_rate,
                        float(np.hypot(b.depth_rms_mm, b.lateral_rms_mm)),
                        t.pairs_per_s,
                    )
                    for b, t in zip(s.bins, s.tracked, strict=True)
                ],
            )
            for s in scores
        ],
        figure,
        f"{result.machine}; {config.per_bin} viewpoints per bin, seed {config.seed}",
    )
    return result
