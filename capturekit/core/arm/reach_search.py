"""The reach's search: IK branch × shoulder/elbow bias, fastest first, until one keeps clear.

``reach_options`` lists the candidates (each IK branch with each bias whose time scaling
exists), sorted by duration. ``search_reference`` checks them one by one, as the planner
always has: the joint limits at 41 samples of the path, then every sphere of the clearance
model against the target (at its predicted pose at each sample) and the base. The first
candidate that keeps ``reach_clearance`` from the target and ``base_clearance`` from the
base is the reach; if none does, the failure quotes the best target clearance seen.

``search_screened`` makes the same choice, faster: the paths, limits and sample times of a
block of candidates at once (the same floats as the reference), the clearances through
``ClearanceScreen``, which rejects a candidate on one sphere closer than the limit and
measures the smallest distance only where a candidate may pass. Every decision is taken
with a margin (``DECISION_MARGIN_M``) above the screen's rounding; a candidate within it
of a limit is decided by the reference's clearance. So the chosen reach (branch, bias, time
scaling) is the reference's, bit for bit; the clearances it reports are the reference's to
rounding (~1e-15 m, the distances' summation order).
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from capturekit.core.arm.clearance import Clearance, ClearanceModel
from capturekit.core.arm.clearance_screen import Bound, ClearanceScreen, ScreenResult
from capturekit.core.arm.profiles import SmoothProfile, times_at
from capturekit.core.arm.reach import ArmLimits, ReachPlan, reach_profile, reach_profiles
from capturekit.core.spatial.frames import FloatArray

IntArray = NDArray[np.int_]

BIASES_DEG = (-30.0, -15.0, 0.0, 15.0, 30.0)
"""The bias grid on the shoulder and on the elbow (sin(πs)·b bows the joint-space line)."""

PATH_SAMPLES = 41
"""Points along each candidate path where the limits and clearances are checked."""

MAX_REACH_CHECKS = 200
"""Reach candidates (IK branch × bias, fastest first) checked for clearance before giving up."""

MAX_FREE_FLOATING_CHECKS = 40
"""The same for the free-floating plan, whose candidates each cost a momentum integration."""

DECISION_MARGIN_M = 1e-9
"""Screened distances this close to a limit go to the reference (their rounding is ~1e-15 m)."""


class ReachSearch(enum.Enum):
    """How the planner checks its reach candidates."""

    SCREENED = "screened"  # blocks of candidates at once through ClearanceScreen (default)
    REFERENCE = "reference"  # one by one, every sphere (the original search; for tests, bench)


@dataclass(frozen=True)
class ReachOption:
    duration_s: float
    q1: FloatArray
    bias: FloatArray
    profile: SmoothProfile


def reach_options(
    candidates: Sequence[FloatArray], q0: FloatArray, limits: ArmLimits, *, batched: bool = True
) -> list[ReachOption]:
    """Each IK branch with each bias whose time scaling exists, fastest first (a stable
    sort: equal durations keep the branch-then-bias order). ``batched``: the time scalings
    by ``reach_profiles`` (the same floats as ``reach_profile`` one by one)."""
    biases = [
        np.radians([0.0, b2, b3, 0.0, 0.0, 0.0])
        for b2, b3 in itertools.product(BIASES_DEG, repeat=2)
    ]
    pairs = list(itertools.product(candidates, biases))
    if batched and pairs:
        profiles = reach_profiles(
            np.array([q1 - q0 for q1, _ in pairs]), np.array([b for _, b in pairs]), limits
        )
    else:
        profiles = [reach_profile(q1 - q0, b, limits) for q1, b in pairs]
    options = [
        ReachOption(prof.duration_s, q1, bias, prof)
        for (q1, bias), prof in zip(pairs, profiles, strict=True)
        if prof is not None
    ]
    options.sort(key=lambda o: o.duration_s)
    return options


ReAim = Callable[[ReachPlan, FloatArray], tuple[ReachPlan | None, FloatArray, float]]
"""(plan, sample times) → (re-aimed plan or None, T_base_from_target at the samples, the
base's turn in degrees): the free-floating plan's fixed point (``CapturePlanner``)."""


@dataclass(frozen=True)
class SearchProblem:
    """What a search needs: the start, the models and limits, and the target's predicted
    pose in the base frame at given times (``predict``: (n,) → (n, 4, 4))."""

    t0_s: float
    q0: FloatArray
    predict: Callable[[FloatArray], FloatArray]
    model: ClearanceModel
    limits: ArmLimits
    reach_clearance_m: float
    base_clearance_m: float
    samples: FloatArray = field(default_factory=lambda: np.linspace(0.0, 1.0, PATH_SAMPLES))

    def passes(self, c: Clearance) -> bool:
        return c.target_m >= self.reach_clearance_m and c.base_m >= self.base_clearance_m

    def within_limits(self, qs: FloatArray) -> bool:
        lim = self.limits
        return not (np.any(qs < lim.q_min - 1e-9) or np.any(qs > lim.q_max + 1e-9))


@dataclass(frozen=True)
class SearchOutcome:
    """The reach, or None and the worst clearances of the candidate with the best target
    clearance among those checked (for the failure's reason); the free base's turns seen;
    how many candidates were taken up (the one chosen included)."""

    reach: ReachPlan | None
    best_clearance: Clearance | None
    base_turns_deg: tuple[float, ...] = ()
    checked: int = 0

    def failure_reason(self, reach_clearance_m: float, base_clearance_m: float) -> str:
        """The capture's failure reason when no candidate passed."""
        clear, turns = self.best_clearance, self.base_turns_deg
        shown = "none" if clear is None else f"{clear.target_m:.3f} m"
        free = (
            f"; the free base turns by {min(turns):.0f}–{max(turns):.0f}° during the reaches tried"
            if turns
            else ""
        )
        return (
            f"no reach path keeps {reach_clearance_m} m from the target and "
            f"{base_clearance_m} m from the base within the joint limits "
            f"(best target clearance {shown}{free})"
        )


def search_reference(
    problem: SearchProblem, options: Sequence[ReachOption], reaim: ReAim | None = None
) -> SearchOutcome:
    """The candidates one by one, every sphere at every sample (module docstring)."""
    t0, q0, samples = problem.t0_s, problem.q0, problem.samples
    best_clear: Clearance | None = None
    turns: list[float] = []
    for k, opt in enumerate(options):
        prof = opt.profile
        plan = ReachPlan(t0, q0, opt.q1, opt.bias, prof, Clearance(0.0, 0.0, 0.0, 0.0))
        times = t0 + np.array([prof.time_at(s) for s in samples])
        if reaim is not None:
            # The base turns as the arm moves: aim at the pre-grasp pose as seen from the
            # base's predicted final pose (a fixed point in q1).
            aimed, T_bt, turn = reaim(plan, times)
            turns.append(turn)
            if aimed is None:
                continue
            plan, prof = aimed, aimed.profile
        else:
            T_bt = problem.predict(times)
        qs = np.array([plan.at_progress(s)[0] for s in samples])
        if not problem.within_limits(qs):
            continue
        worst = Clearance.worst_of(problem.model.clearance(qs, T_bt))
        if best_clear is None or worst.target_m > best_clear.target_m:
            best_clear = worst
        if problem.passes(worst):
            reach = ReachPlan(t0, q0, plan.q1, opt.bias, prof, worst)
            return SearchOutcome(reach, None, tuple(turns), k + 1)
    return SearchOutcome(None, best_clear, tuple(turns), len(options))


class _Verdict(enum.Enum):
    PASS = "pass"
    FAIL = "fail"
    DOUBT = "doubt"  # within the margin of a limit, or beyond the screen: the reference decides


def _verdict(res: ScreenResult, j: int, problem: SearchProblem) -> _Verdict:
    tb, target = res.target_bound[j], float(res.target_m[j])
    if tb is Bound.BELOW:
        return _Verdict.FAIL
    if tb is not Bound.EXACT or abs(target - problem.reach_clearance_m) <= DECISION_MARGIN_M:
        return _Verdict.DOUBT
    if target < problem.reach_clearance_m:
        return _Verdict.FAIL
    bb, base = res.base_bound[j], float(res.base_m[j])
    if bb is Bound.BELOW:
        return _Verdict.FAIL
    if bb is not Bound.EXACT or abs(base - problem.base_clearance_m) <= DECISION_MARGIN_M:
        return _Verdict.DOUBT
    return _Verdict.PASS if base >= problem.base_clearance_m else _Verdict.FAIL


@dataclass
class _Block:
    """A block of candidates: their paths at the samples; the target's poses there on demand
    (``poses``, for the candidates within the joint limits: ``rows`` maps a candidate of the
    block to its row there)."""

    problem: SearchProblem
    options: list[ReachOption]
    qs: FloatArray  # (n, S, 6)
    rows: dict[int, int]

    def poses(self, rows: IntArray, samples: IntArray) -> FloatArray:
        """(k, s, 4, 4) the target's predicted pose at those samples of those rows' paths (the
        sample times by ``times_at``: ``time_at``'s bisection, elementwise)."""
        inside = sorted(self.rows, key=self.rows.__getitem__)
        profiles = [self.options[inside[r]].profile for r in rows.tolist()]
        times = self.problem.t0_s + times_at(profiles, self.problem.samples[samples])
        out: FloatArray = self.problem.predict(times.reshape(-1))
        return out.reshape(len(rows), len(samples), 4, 4)

    def T_bt(self, j: int) -> FloatArray:
        """(S, 4, 4) the target's poses along candidate ``j``'s path."""
        return self.poses(np.array([self.rows[j]]), np.arange(len(self.problem.samples)))[0]


def _block(problem: SearchProblem, options: list[ReachOption]) -> _Block:
    """The paths (``ReachPlan.at_progress``'s arithmetic) and the joint-limit check of a
    block at once."""
    s = problem.samples
    sn = np.array([math.sin(math.pi * x) for x in s])
    q1 = np.array([o.q1 for o in options])
    bias = np.array([o.bias for o in options])
    d = q1 - problem.q0
    qs = problem.q0 + s[None, :, None] * d[:, None, :] + sn[None, :, None] * bias[:, None, :]
    lim = problem.limits
    inside = ~(
        np.any(qs < lim.q_min - 1e-9, axis=(1, 2)) | np.any(qs > lim.q_max + 1e-9, axis=(1, 2))
    )
    return _Block(problem, options, qs, {int(i): r for r, i in enumerate(np.flatnonzero(inside))})


def search_screened(
    problem: SearchProblem,
    options: Sequence[ReachOption],
    screen: ClearanceScreen,
    first_block: int = 16,
) -> SearchOutcome:
    """``search_reference``'s choice by the screen (module docstring): a first block of the
    fastest candidates, then the rest."""
    t0, q0 = problem.t0_s, problem.q0
    seen: list[tuple[int, _Block, int, float, bool]] = []  # (index, block, j, target, exact)
    for lo, hi in ((0, first_block), (first_block, len(options))):
        if lo >= hi:
            continue
        blk = _block(problem, list(options[lo:hi]))
        rows = sorted(blk.rows.items())
        res = screen.screen(
            blk.qs[[j for j, _ in rows]], blk.poses, problem.reach_clearance_m,
            problem.base_clearance_m, DECISION_MARGIN_M,
        )  # fmt: skip
        for j, r in rows:
            verdict = _verdict(res, r, problem)
            exact_worst = None
            if verdict is _Verdict.DOUBT:
                exact_worst = Clearance.worst_of(problem.model.clearance(blk.qs[j], blk.T_bt(j)))
                verdict = _Verdict.PASS if problem.passes(exact_worst) else _Verdict.FAIL
                target, exact = exact_worst.target_m, True
            else:
                target, exact = float(res.target_m[r]), res.target_bound[r] is Bound.EXACT
            seen.append((lo + j, blk, j, target, exact))
            if verdict is _Verdict.PASS:
                worst = exact_worst or screen.worst(blk.qs[j], blk.T_bt(j))
                o = blk.options[j]
                reach = ReachPlan(t0, q0, o.q1, o.bias, o.profile, worst)
                return SearchOutcome(reach, None, (), lo + j + 1)
    return SearchOutcome(None, _best(seen, screen), (), len(options))


def _best(
    seen: list[tuple[int, _Block, int, float, bool]], screen: ClearanceScreen
) -> Clearance | None:
    """The reference's best clearance: the worst clearances of the first candidate with the
    largest target clearance. Candidates rejected on a bound are measured in full only if
    their bound exceeds the best exact value."""
    if not seen:
        return None
    values = {k: (v if exact else None) for k, _b, _j, v, exact in seen}
    best = max((v for v in values.values() if v is not None), default=-math.inf)
    for k, blk, j, ub, exact in sorted(seen, key=lambda s: -s[3]):
        if exact or ub <= best:
            continue
        v = screen.worst(blk.qs[j], blk.T_bt(j)).target_m
        values[k] = v
        best = max(best, v)
    for k, blk, j, _v, _e in seen:
        if values[k] is not None and values[k] == best:
            return screen.worst(blk.qs[j], blk.T_bt(j))
    return None
