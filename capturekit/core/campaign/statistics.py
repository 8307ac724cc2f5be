"""Success statistics of a campaign: binomial confidence intervals, memory growth."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Proportion:
    """k successes of n with a two-sided confidence interval."""

    successes: int
    trials: int
    low: float
    high: float
    confidence: float
    method: str

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else float("nan")


def _z(confidence: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(0.5 + confidence / 2.0))


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> Proportion:
    """Wilson's score interval: good coverage at every n and p, never outside [0, 1]."""
    if not 0 <= successes <= trials:
        raise ValueError(f"expected 0 <= successes <= trials, got {successes} of {trials}")
    if trials == 0:
        return Proportion(0, 0, 0.0, 1.0, confidence, "wilson")
    z = _z(confidence)
    n, p = float(trials), successes / trials
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2.0 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n))
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return Proportion(successes, trials, low, high, confidence, "wilson")


def clopper_pearson_interval(successes: int, trials: int, confidence: float = 0.95) -> Proportion:
    """The exact (conservative) binomial interval from beta quantiles."""
    from scipy.stats import beta

    if not 0 <= successes <= trials:
        raise ValueError(f"expected 0 <= successes <= trials, got {successes} of {trials}")
    if trials == 0:
        return Proportion(0, 0, 0.0, 1.0, confidence, "clopper-pearson")
    a = 1.0 - confidence
    k, n = successes, trials
    low = 0.0 if k == 0 else float(beta.ppf(a / 2.0, k, n - k + 1))
    high = 1.0 if k == n else float(beta.ppf(1.0 - a / 2.0, k + 1, n - k))
    return Proportion(k, n, low, high, confidence, "clopper-pearson")


def rss_slope_mb_per_run(run_order: Sequence[float], rss_mb: Sequence[float]) -> float:
    """Least-squares slope of a worker's RSS over its runs (MB per run)."""
    x, y = np.asarray(run_order, float), np.asarray(rss_mb, float)
    if x.size < 2 or np.ptp(x) == 0:
        return float("nan")
    return float(np.polyfit(x, y, 1)[0])
