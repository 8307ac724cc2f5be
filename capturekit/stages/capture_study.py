"""Stage ``bench capture``: the capture study on the ground-truth loop (docs/capture.md).

Every case starts at the desired rendezvous pose (Eq. 49) with ideal navigation, the
target in its steady motion, and runs the arm's capture at once:

- the paper's three-axis target with CP&C and with the separated method;
- spin-stabilised targets (1, 2, 5 °/s about ``target.spin.axis``) and a torque-free
  tumbling target, the base following the target (the approach controller keeps the
  rendezvous pose relative to it);
- the same spinning targets with the base holding its pose in Σ_O2, so that the arm alone
  must follow the rotation (its prediction of the target's motion).

Writes a JSON file with every row and returns the Markdown table.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from capturekit.core.config.scenario import Scenario
from capturekit.io.atomic import atomic_write_bytes, ensure_run_folder
from capturekit.io.manifest import versions
from capturekit.io.published import read_published


def paper_capture_s() -> float:
    """The paper's arm motion (s): from its command, when the desired pose is reached, to
    the grasp (``data/paper2010-published.toml``, read by ``io.published``)."""
    closed_loop = read_published()["closed_loop"]
    return float(closed_loop["captured_s"]) - float(closed_loop["reached_desired_pose_s"])


@dataclass(frozen=True)
class CaptureCase:
    name: str
    planner: str
    overrides: tuple[str, ...] = ()
    base_hold: str = "relative"  # or "inertial"


DEFAULT_CASES: tuple[CaptureCase, ...] = (
    CaptureCase("three-axis", "cpc"),
    CaptureCase("three-axis", "separated"),
    *(
        CaptureCase(f"spin {r:g}°/s", "cpc", ('target.mode="spin"', f"target.spin.rate_deg_s={r}"))
        for r in (1.0, 2.0, 5.0)
    ),
    CaptureCase("tumbling", "cpc", ('target.mode="tumbling"',)),
    *(
        CaptureCase(
            f"spin {r:g}°/s",
            "cpc",
            ('target.mode="spin"', f"target.spin.rate_deg_s={r}"),
            base_hold="inertial",
        )
        for r in (1.0, 2.0, 5.0)
    ),
)


@dataclass(frozen=True)
class CaptureStudyConfig:
    scenario: Scenario
    out: Path
    cases: tuple[CaptureCase, ...] = DEFAULT_CASES


@dataclass(frozen=True)
class CaptureStudyResult:
    rows: list[dict[str, Any]]
    wall_time_s: float

    def markdown(self) -> str:
        def f(v: Any, fmt: str) -> str:
            if v is None or (isinstance(v, float) and math.isnan(v)):
                return "–"
            return format(v, fmt)

        lines = [
            "| case | planner | base | captured | time to capture (s) | EE error at grasp "
            "(mm, °) | base disturbance (mm, °) | min clearance (m): all / bus / panel "
            "| contacts | failure reason |",
            "|---|---|---|---|---:|---:|---:|---:|---:|---|",
        ]
        for r in self.rows:
            lines.append(
                f"| {r['case']} | {r['planner']} | {r['base_hold']} | "
                f"{'yes' if r['success'] else 'no'} | {f(r['time_to_capture_s'], '.2f')} | "
                f"{f(r['ee_error_at_grasp_mm'], '.3f')}, {f(r['ee_error_at_grasp_deg'], '.3f')} | "
                f"{f(r['base_position_disturbance_mm'], '.2f')}, "
                f"{f(r['base_attitude_disturbance_deg'], '.3f')} | "
                f"{f(r['min_clearance_m'], '.3f')} / {f(r['min_clearance_bus_m'], '.3f')} / "
                f"{f(r['min_clearance_panel_m'], '.3f')} | {r['collisions']} | "
                f"{r['failure_reason'] or ''} |"
            )
        lines.append("")
        lines.append(f"The paper's arm: {paper_capture_s():.2f} s from command to grasp.")
        return "\n".join(lines)


def capture_study(config: CaptureStudyConfig) -> CaptureStudyResult:
    """Run every case; write the rows as JSON to ``config.out``."""
    from capturekit.sim.capture_run import capture_scenario, run_capture

    t0 = time.perf_counter()
    rows = []
    for case in config.cases:
        sc = capture_scenario(
            config.scenario, *case.overrides, co_moving=case.base_hold == "relative"
        )
        run = run_capture(sc, case.planner, base_hold=case.base_hold)
        rows.append(
            {
                "case": case.name,
                "base_hold": case.base_hold,
                **run.row(),
                "wall_time_s": run.wall_time_s,
                "distance_query_ms": run.distance_query_ms,
            }
        )
    result = CaptureStudyResult(rows, time.perf_counter() - t0)
    ensure_run_folder(config.out.parent)
    payload = {"benchmark": "capture", "rows": rows, "versions": versions()}
    atomic_write_bytes(config.out, (json.dumps(payload, indent=2) + "\n").encode())
    return result
