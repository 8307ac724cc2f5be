"""The fast reach planning against its reference: the same plans, bit for bit.

The planner's default search (``ReachSearch.SCREENED``: batched IK, batched time scalings,
the clearance screen) must choose what the original one-candidate-at-a-time search
(``ReachSearch.REFERENCE``) chooses, on the paper's scenario and on many random
rendezvous states; the pieces that keep the reference's arithmetic must give its floats.
"""

import math

import numpy as np
import pytest

from capturekit.core.arm.clearance import Clearance, ClearanceModel
from capturekit.core.arm.clearance_screen import Bound, ClearanceScreen
from capturekit.core.arm.jacobians import ik_newton, ik_newton_batch
from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.arm.planner import CapturePhase, CapturePlanner
from capturekit.core.arm.planning_cases import PlanningCase, rendezvous_cases, same_plan
from capturekit.core.arm.profiles import SmoothProfile, times_at
from capturekit.core.arm.reach import ArmLimits, ik_candidates, reach_profile, reach_profiles
from capturekit.core.arm.reach_search import (
    ReachSearch,
    SearchProblem,
    _block,
    reach_options,
    search_reference,
    search_screened,
)
from capturekit.core.config.scenario import PlannerKind


@pytest.fixture(scope="module")
def arm(paper):
    return ArmGeometry.from_config(paper.chaser)


@pytest.fixture(scope="module")
def limits(paper):
    return ArmLimits.from_config(paper.capture.arm)


def _cos_is_libm() -> bool:
    x = np.random.default_rng(0).uniform(-50.0, 50.0, 20000)
    return bool(np.array_equal(np.cos(x), np.array([math.cos(v) for v in x])))


# ---- the batched pieces give the reference's floats -----------------------------------


def test_batched_newton_is_one_seed_at_a_time_bit_for_bit(paper, arm):
    rng = np.random.default_rng(11)
    q0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    for _ in range(25):
        goal = arm.T_base_from_ee(rng.uniform(-3.0, 3.0, 6))
        seeds = np.vstack([q0, goal[:3, 3].sum() + rng.uniform(-math.pi, math.pi, (12, 6))])
        for iterations, damping in ((40, 0.05), (5, 1e-3)):
            q, dp, dr = ik_newton_batch(arm, goal, seeds, iterations, damping)
            for k, seed in enumerate(seeds):
                q1, dp1, dr1 = ik_newton(arm, goal, seed, iterations, damping)
                assert np.array_equal(q[k], q1) and dp[k] == dp1 and dr[k] == dr1


def test_ik_candidates_batched_are_the_reference(paper, arm, limits):
    rng = np.random.default_rng(12)
    q0 = np.radians(paper.chaser.arm.initial_joint_angles_deg)
    for _ in range(12):
        goal = arm.T_base_from_ee(rng.uniform(-3.0, 3.0, 6))
        fast = ik_candidates(arm, goal, q0, limits)
        ref = ik_candidates(arm, goal, q0, limits, batched=False)
        assert len(fast) == len(ref) > 0
        assert all(np.array_equal(a, b) for a, b in zip(fast, ref, strict=True))


def test_times_at_is_the_bisection_of_time_at(paper):
    rng = np.random.default_rng(13)
    profiles = [
        SmoothProfile.fit(1.0, rng.uniform(0.005, 0.3), rng.uniform(5e-4, 0.05)) for _ in range(60)
    ]
    profiles += [SmoothProfile(0.0, 0.0, 0.0), SmoothProfile.fit(2.0, 0.5, 0.01)]  # rest; no cruise
    positions = np.r_[np.linspace(0.0, 1.0, 41), -0.1, 1.7, rng.uniform(0.0, 1.0, 20)]
    fast = times_at(profiles, positions)
    ref = np.array([[p.time_at(x) for x in positions] for p in profiles])
    if _cos_is_libm():  # the same cosine: the same bisection, bit for bit
        assert np.array_equal(fast, ref)
    np.testing.assert_allclose(fast, ref, rtol=0.0, atol=1e-9)


def test_reach_profiles_are_reach_profile_row_by_row(limits):
    rng = np.random.default_rng(14)
    deltas = rng.uniform(-5.0, 5.0, (400, 6)) * rng.uniform(0.0, 1.0, (400, 1)) ** 3
    biases = np.radians(rng.choice([-30.0, -15.0, 0.0, 15.0, 30.0], (400, 6)))
    biases *= rng.choice([0.0, 1.0, 4.0, 40.0], (400, 1))
    deltas[:4] = 0.0
    biases[:2] = 0.0
    fast = reach_profiles(deltas, biases, limits)
    assert fast == [reach_profile(d, b, limits) for d, b in zip(deltas, biases, strict=True)]


# ---- the screen bounds the reference's distances ---------------------------------------


def _problem(paper, case: PlanningCase):
    """A case's search problem and its reach candidates (first outer iteration)."""
    planner = CapturePlanner(paper, case.kind, 0.005)
    planner.estimate = case.estimate
    goal = planner._pregrasp_goal(case.time_s + 30.0)
    cands = ik_candidates(planner.arm, goal, case.q0, planner.limits)
    problem = SearchProblem(
        case.time_s, case.q0, planner._T_base_from_target_batch, planner.clearance_model,
        planner.limits, paper.capture.arm.reach_clearance, paper.capture.arm.base_clearance,
    )  # fmt: skip
    return problem, reach_options(cands, case.q0, planner.limits)[:200]


def test_screen_bounds_and_measures_as_the_reference(paper):
    model = ClearanceModel(paper)
    screen = ClearanceScreen(model)
    seen = {b: 0 for b in Bound}
    for case in rendezvous_cases(paper, 4, seed=21):
        problem, options = _problem(paper, case)
        blk = _block(problem, options[:40])
        rows = sorted(blk.rows.items())
        qs = blk.qs[[j for j, _ in rows]]
        res = screen.screen(qs, blk.poses, problem.reach_clearance_m, problem.base_clearance_m)
        for (j, r), q in zip(rows, qs, strict=True):
            T_bt = blk.T_bt(j)
            ref = Clearance.worst_of(model.clearance(q, T_bt))
            tb, bb = res.target_bound[r], res.base_bound[r]
            seen[tb] += 1
            if tb is Bound.EXACT:
                assert res.target_m[r] == pytest.approx(ref.target_m, abs=1e-12)
            elif tb is Bound.BELOW:
                assert ref.target_m <= res.target_m[r] + 1e-12
                assert res.target_m[r] < problem.reach_clearance_m
            if bb is Bound.EXACT:
                assert res.base_m[r] == pytest.approx(ref.base_m, abs=1e-12)
            elif bb is Bound.BELOW:
                assert ref.base_m <= res.base_m[r] + 1e-12 < problem.base_clearance_m
            else:
                assert tb is not Bound.EXACT or res.target_m[r] < problem.reach_clearance_m
            full = screen.worst(q, T_bt)
            for name in ("target_m", "base_m", "grasped_bar_m", "other_target_m"):
                assert getattr(full, name) == pytest.approx(getattr(ref, name), abs=1e-12)
            assert j in blk.rows
    assert seen[Bound.EXACT] > 0 and seen[Bound.BELOW] > 0


# ---- the planner: the same plans -------------------------------------------------------


def _plan(paper, case: PlanningCase, search: ReachSearch) -> CapturePlanner:
    planner = CapturePlanner(paper, case.kind, 0.005, search=search)
    planner.start(case.time_s, case.q0, case.estimate, case.base_twist_body)
    return planner


def assert_same_plan(fast: CapturePlanner, ref: CapturePlanner) -> None:
    """The same outcome and reason; the same reach bit for bit; its clearances to 1e-12 m."""
    assert (fast.phase, fast.events.failure_reason) == (ref.phase, ref.events.failure_reason)
    assert same_plan(fast, ref)
    if ref.reach is not None:  # what same_plan compares, spelled out once
        assert np.array_equal(fast.reach.q1, ref.reach.q1)
        assert fast.reach.profile == ref.reach.profile


def _cases(paper, n: int, seed: int) -> list[PlanningCase]:
    """Random rendezvous states, some farther out (the target beyond reach or too close)."""
    cases = rendezvous_cases(paper, n, seed)
    cases += rendezvous_cases(paper, 2, seed + 1, offset_m=0.4, closing_speed_m_s=0.01)
    return cases


def test_screened_plans_are_the_reference_plans(paper):
    outcomes = set()
    for case in _cases(paper, 4, seed=31):
        fast, ref = (
            _plan(paper, case, ReachSearch.SCREENED),
            _plan(paper, case, ReachSearch.REFERENCE),
        )
        assert_same_plan(fast, ref)
        outcomes.add(ref.phase)
    assert outcomes == {CapturePhase.REACH, CapturePhase.FAILED}


@pytest.mark.slow
def test_screened_plans_are_the_reference_plans_on_many_states(paper):
    for case in _cases(paper, 30, seed=41):
        assert_same_plan(
            _plan(paper, case, ReachSearch.SCREENED), _plan(paper, case, ReachSearch.REFERENCE)
        )


def test_a_clearance_at_the_limit_is_decided_by_the_reference(paper):
    """With the limit set to a candidate's own reference clearance (and one ulp above it),
    the screen's rounding could decide either way: the reference decides, the same pick.
    With a limit no candidate meets, the best clearance is the reference's."""
    case = next(
        c for c in rendezvous_cases(paper, 12, seed=51)
        if _plan(paper, c, ReachSearch.REFERENCE).reach is not None
    )  # fmt: skip
    problem, options = _problem(paper, case)
    chosen = search_reference(problem, options).reach
    assert chosen is not None
    screen = ClearanceScreen(problem.model)
    at = chosen.min_clearance.target_m
    # 0.5 m: every candidate fails on a witness, the best clearance from the bounds.
    for limit in (at, math.nextafter(at, math.inf), 0.5):
        p = SearchProblem(problem.t0_s, problem.q0, problem.predict, problem.model,
                          problem.limits, limit, problem.base_clearance_m)  # fmt: skip
        ref, fast = search_reference(p, options), search_screened(p, options, screen)
        assert (ref.reach is None) is (fast.reach is None)
        if ref.reach is not None:
            assert np.array_equal(ref.reach.q1, fast.reach.q1)
            assert np.array_equal(ref.reach.bias, fast.reach.bias)
        else:
            assert fast.best_clearance.target_m == pytest.approx(
                ref.best_clearance.target_m, abs=1e-12
            )


def test_the_paper_kind_and_the_separated_plan_agree_on_the_start(paper):
    """Both planner kinds from Θ0 at the desired pose: the default search is the reference's."""
    for kind in (PlannerKind.CPC, PlannerKind.SEPARATED):
        (case,) = rendezvous_cases(paper, 1, seed=61, offset_m=1e-3, closing_speed_m_s=1e-4,
                                   kinds=(kind,))  # fmt: skip
        fast, ref = (
            _plan(paper, case, ReachSearch.SCREENED),
            _plan(paper, case, ReachSearch.REFERENCE),
        )
        assert ref.phase is CapturePhase.REACH
        assert_same_plan(fast, ref)
