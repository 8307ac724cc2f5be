"""The rounds of sampling and fitting the feature algorithms share: each round samples the
images' edges about the current pose in a window and takes a few Gauss–Newton steps from
it; of several hypotheses the verified fit of the smallest RMS wins."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any, Protocol, TypeVar


class _Fit(Protocol):
    @property
    def pose(self) -> Any: ...

    @property
    def rms_px(self) -> float: ...


FitT = TypeVar("FitT", bound=_Fit)
Rounds = Sequence[tuple[float, int]]
"""(search window in px, Gauss–Newton iterations) per round."""


def refine_in_rounds(
    pose: Any, rounds: Rounds, step: Callable[[Any, float, int], FitT | None]
) -> FitT | None:
    """``step(pose, window_px, iterations)`` round after round, each from the last fit's
    pose; None as soon as a round does not fit."""
    fit: FitT | None = None
    for window, iterations in rounds:
        fit = step(pose, window, iterations)
        if fit is None:
            return None
        pose = fit.pose
    return fit


def best_verified(
    hyps: Iterable[Any],
    rounds: Rounds,
    step: Callable[[Any, float, int], FitT | None],
    verified: Callable[[FitT], bool],
) -> FitT | None:
    """Of the hypotheses' fits (``refine_in_rounds``) that pass ``verified``, the one of
    the smallest RMS; None where none does."""
    best: FitT | None = None
    for pose in hyps:
        fit = refine_in_rounds(pose, rounds, step)
        if fit is None or not verified(fit):
            continue
        if best is None or fit.rms_px < best.rms_px:
            best = fit
    return best
