"""The Markdown tables of ``capturekit bench features`` (``stages.bench_features``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from capturekit.stages.bench_features import BenchFeaturesResult, FeatureScores


def _f(x: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}f}"


def _pct(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100.0 * x:.1f} %"


def _study(s: FeatureScores, baseline_ms: float) -> list[str]:
    b = s.bins
    head = " | ".join(f"{x.range_lo_m:g}–{x.range_hi_m:g}" for x in b)
    rows = [
        ("viewpoints", [str(x.viewpoints) for x in b]),
        ("wholly in both images", [str(x.in_view) for x in b]),
        ("recognised, all", [_pct(x.recognition) for x in b]),
        ("recognised, wholly in view", [_pct(x.recognition_in_view) for x in b]),
        (
            "wrong (> 2 cm or 2°), of the recognised",
            [f"{x.wrong} ({_pct(x.wrong_rate)})" for x in b],
        ),
        ("depth RMS (mm)", [_f(x.depth_rms_mm) for x in b]),
        ("lateral RMS (mm)", [_f(x.lateral_rms_mm) for x in b]),
        ("axis RMS (°)", [_f(x.axis_rms_deg, 3) for x in b]),
        (
            "position / axis p99 (mm, °)",
            [f"{_f(x.position_p99_mm)} / {_f(x.axis_p99_deg, 3)}" for x in b],
        ),
        (f"NEES ({max((x.nees_dof for x in b), default=0)} dof)", [_f(x.nees) for x in b]),
        ("ms per pair from scratch (median)", [_f(x.ms_median, 1) for x in b]),
    ]
    t = s.tracked
    rows += [
        ("tracked: frames (ok)", [f"{x.frames} ({x.ok})" for x in t]),
        (
            "tracked: position / axis RMS (mm, °)",
            [f"{_f(x.position_rms_mm)} / {_f(x.axis_rms_deg, 3)}" for x in t],
        ),
        ("tracked: ms per pair (median)", [_f(x.ms_median) for x in t]),
        ("tracked: pairs/s, one core", [_f(x.pairs_per_s, 0) for x in t]),
        ("baseline between them: ms per pair", [_f(x.baseline_ms) for x in t]),
        ("tracked: time / baseline's", [_f(x.ratio) for x in t]),
    ]
    lines = [
        f"## {s.scenario}: {s.feature} ({s.kind}), `{s.algorithm}`",
        "",
        f"| range (m) | {head} |",
        "|---|" + "---:|" * len(b),
    ]
    lines += [f"| {name} | {' | '.join(vals)} |" for name, vals in rows]
    return [*lines, ""]


def markdown(r: BenchFeaturesResult) -> str:
    lines = [
        f"# Feature algorithms on the {r.scenario} scenario: {r.per_bin} viewpoints per range "
        f"bin (seed {r.seed})",
        "",
        f"{r.machine}. Each viewpoint rendered once (its Sun, noise σ × 1–2) and measured from "
        "scratch; tracked: sequences of frames in slow relative motion (10 mm and 0.25° per "
        "frame), one algorithm instance each. Errors of Σ_F's origin and of the observed axes "
        "(a ring's roll is unobserved); the cameras' exact model. Baseline, same process: "
        "`subpixel` tracking the paper's support, one call after each tracked frame, "
        f"{r.baseline_ms:.2f} ms per pair over the run ({1000.0 / r.baseline_ms:.0f} pairs/s).",
        "",
    ]
    lines += _summary(r)
    for s in r.scores:
        lines += _study(s, r.baseline_ms)
    return "\n".join(lines)


def _summary(r: BenchFeaturesResult) -> list[str]:
    """One row per study at its kind's typical range (``TYPICAL_RANGE_M``)."""
    from capturekit.stages.bench_features import TYPICAL_RANGE_M

    lines = [
        "## At the typical range",
        "",
        "| scenario: feature, algorithm | range (m) | recognised | wrong | position RMS (mm) "
        "| axis RMS (°) | position / axis p99 (mm, °) | tracked pairs/s, one core "
        "| tracked / baseline |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in r.scores:
        at = TYPICAL_RANGE_M.get(s.kind, s.bins[0].range_lo_m)
        k = next((i for i, b in enumerate(s.bins) if b.range_lo_m <= at < b.range_hi_m), 0)
        b, t = s.bins[k], s.tracked[k]
        pos = math.hypot(b.depth_rms_mm, b.lateral_rms_mm)
        lines.append(
            f"| {s.scenario}: {s.feature}, `{s.algorithm}` | {b.range_lo_m:g}–{b.range_hi_m:g} "
            f"| {_pct(b.recognition)} | {b.wrong} ({_pct(b.wrong_rate)}) | {_f(pos)} "
            f"| {_f(b.axis_rms_deg, 3)} | {_f(b.position_p99_mm)} / {_f(b.axis_p99_deg, 3)} "
            f"| {_f(t.pairs_per_s, 0)} | {_f(t.ratio)} |"
        )
    return [*lines, ""]
