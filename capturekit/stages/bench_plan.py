"""Benchmark ``bench plan``: the capture's reach planning, the screened search against the
reference search in the same run.

Each attempt is what the arm controller does when the capture starts (or is retried): a
new ``CapturePlanner`` and its ``start`` from the joints, the target estimate and the base
twist — here from ``core.arm.planning_cases.rendezvous_cases``, seeded states near the
desired rendezvous pose like the paper run's four attempts (still closing at up to
5 cm/s, most refused, some planned). Both searches plan every attempt, interleaved, each
timed ``repeats`` times (the fastest counts: the machine is shared); the plans must be the
same (``planning_cases.same_plan``).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from capturekit.core.config.scenario import Scenario
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
from capturekit.io.manifest import machine, versions


@dataclass(frozen=True)
class BenchPlanConfig:
    scenario: Scenario
    out: Path
    attempts: int = 8
    repeats: int = 2
    seed: int = 2010


@dataclass(frozen=True)
class PlanAttempt:
    name: str
    outcome: str  # "planned", or the failure reason
    reference_s: float
    screened_s: float
    same_plan: bool
    reference_cpu_s: float  # this process's CPU time (what other processes on the machine
    screened_cpu_s: float  # take from the wall time does not count)


@dataclass(frozen=True)
class BenchPlanResult:
    machine: str
    seed: int
    repeats: int
    attempts: tuple[PlanAttempt, ...]

    @property
    def reference_mean_s(self) -> float:
        return sum(a.reference_s for a in self.attempts) / len(self.attempts)

    @property
    def screened_mean_s(self) -> float:
        return sum(a.screened_s for a in self.attempts) / len(self.attempts)

    @property
    def cpu_ratio(self) -> float:
        return sum(a.reference_cpu_s for a in self.attempts) / sum(
            a.screened_cpu_s for a in self.attempts
        )

    @property
    def screened_max_s(self) -> float:
        return max(a.screened_s for a in self.attempts)

    @property
    def all_same(self) -> bool:
        return all(a.same_plan for a in self.attempts)

    def markdown(self) -> str:
        lines = [
            f"reach planning per attempt, {len(self.attempts)} attempts (seed {self.seed}, "
            f"fastest of {self.repeats}), {self.machine}",
            "",
            "| attempt | outcome | reference (s) | screened (s) | ratio | same plan |",
            "|---|---|---:|---:|---:|---|",
        ]
        for a in self.attempts:
            lines.append(
                f"| {a.name} | {a.outcome[:60]} | {a.reference_s:.3f} | {a.screened_s:.4f} | "
                f"{a.reference_s / a.screened_s:.1f} | {'yes' if a.same_plan else 'NO'} |"
            )
        lines += [
            f"| mean | | {self.reference_mean_s:.3f} | {self.screened_mean_s:.4f} | "
            f"{self.reference_mean_s / self.screened_mean_s:.1f} | "
            f"{'yes' if self.all_same else 'NO'} |",
            "",
            f"slowest screened attempt {self.screened_max_s:.4f} s; CPU time of this "
            f"process, reference/screened: {self.cpu_ratio:.1f}",
        ]
        return "\n".join(lines)


def bench_plan(config: BenchPlanConfig) -> BenchPlanResult:
    """Time both searches on the same attempts (module docstring); write the JSON."""
    from capturekit.core.arm.planner import CapturePlanner
    from capturekit.core.arm.planning_cases import PlanningCase, rendezvous_cases, same_plan
    from capturekit.core.arm.reach_search import ReachSearch

    sc = config.scenario
    dt = 1.0 / sc.simulation.control_rate_hz

    def attempt(case: PlanningCase, search: ReachSearch) -> tuple[CapturePlanner, float, float]:
        t0, c0 = time.perf_counter(), time.process_time()
        planner = CapturePlanner(sc, case.kind, dt, search=search)
        planner.start(case.time_s, case.q0, case.estimate, case.base_twist_body)
        return planner, time.perf_counter() - t0, time.process_time() - c0

    rows = []
    ref_s, new_s = ReachSearch.REFERENCE, ReachSearch.SCREENED
    for case in rendezvous_cases(sc, config.attempts, config.seed):
        wall = {s: float("inf") for s in ReachSearch}
        cpu = dict(wall)
        plans: dict[ReachSearch, CapturePlanner] = {}
        for _ in range(config.repeats):
            for search in (ref_s, new_s):
                plans[search], w, c = attempt(case, search)
                wall[search], cpu[search] = min(wall[search], w), min(cpu[search], c)
        ref = plans[ref_s]
        outcome = "planned" if ref.reach is not None else str(ref.events.failure_reason)
        same = same_plan(plans[new_s], ref)
        rows.append(
            PlanAttempt(case.name, outcome, wall[ref_s], wall[new_s], same, cpu[ref_s], cpu[new_s])
        )
    result = BenchPlanResult(machine(), config.seed, config.repeats, tuple(rows))
    ensure_run_folder(config.out.parent)
    payload = {
        "benchmark": "plan",
        **asdict(result),
        "reference_mean_s": result.reference_mean_s,
        "screened_mean_s": result.screened_mean_s,
        "screened_max_s": result.screened_max_s,
        "ratio": result.reference_mean_s / result.screened_mean_s,
        "cpu_ratio": result.cpu_ratio,
        "all_same_plan": result.all_same,
        "versions": versions(),
    }
    atomic_write_bytes(config.out, (json.dumps(payload, indent=2) + "\n").encode())
    return result
