"""The rounds of sampling and fitting the feature algorithms share."""

from __future__ import annotations

from dataclasses import dataclass

from capturekit.vision.features.rounds import best_verified, refine_in_rounds


@dataclass(frozen=True)
class Fit:
    pose: float
    rms_px: float


def halve(pose: float, window: float, iterations: int) -> Fit | None:
    """A toy step: the pose moves halfway to 0 per iteration; no fit beyond 100."""
    if abs(pose) > 100.0:
        return None
    p = pose * 0.5**iterations
    return Fit(p, abs(p) + window)


def test_each_round_starts_from_the_last_fit():
    fit = refine_in_rounds(8.0, ((3.0, 1), (2.0, 2)), halve)
    assert fit == Fit(1.0, 3.0)
    assert refine_in_rounds(8.0, (), halve) is None
    assert refine_in_rounds(200.0, ((3.0, 1),), halve) is None


def test_the_verified_fit_of_the_smallest_rms_wins():
    rounds = ((1.0, 1),)
    assert best_verified([8.0, -2.0, 4.0], rounds, halve, lambda f: True) == Fit(-1.0, 2.0)
    assert best_verified([8.0, -2.0, 4.0], rounds, halve, lambda f: f.pose > 0) == Fit(2.0, 3.0)
    assert best_verified([200.0, 8.0], rounds, halve, lambda f: f.pose > 10) is None
    assert best_verified([], rounds, halve, lambda f: True) is None
