"""Peak RSS of the stages against mission length at 200 Hz:
``python -m tests.faults.bench_rss [--stages simulate,render,replay,report] 75 600 3600``
prints one row per duration and stage (each command in its own process, one run folder
per duration: simulate, then render of its truth, then the closed loop of the same length
with ``--sensing truth`` (the ideal measurements: the cameras in the loop would render and
measure 4 pairs per simulated second), then the report of the folder). ``render``'s
processes: the stage's own (it reads the truth and writes the bag) and its largest render
worker. The 3600 s row takes many minutes; run it with ``nice -n 10``."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

_CHILD = """
import resource, sys
from capturekit.cli import main
code = 0
try:
    main()
except SystemExit as exc:
    code = exc.code or 0
own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(own, children, file=sys.stderr)
sys.exit(code)
"""
STAGES = ("simulate", "render", "replay", "report")


def _argv(stage: str, duration_s: float, run_dir: Path) -> list[str]:
    run = ["--run", str(run_dir), "-q"]
    if stage == "simulate":
        return ["simulate", *run, "--set", f"simulation.duration_s={duration_s}"]
    if stage == "render":
        return ["render", *run, "--set", f"simulation.duration_s={duration_s}"]
    if stage == "replay":
        return [
            "replay",
            *run,
            "--sensing",
            "truth",
            "--set",
            f"simulation.duration_s={duration_s}",
            "--set",
            f"closed_loop.duration_s={duration_s}",
        ]
    if stage == "report":
        return ["report", *run]
    raise ValueError(f"unknown stage {stage!r}; expected one of {', '.join(STAGES)}")


def stage_peak_rss_mb(stage: str, duration_s: float, run_dir: Path) -> tuple[float, float, float]:
    """Peak RSS (MB) of the stage's process and of its largest child process, and its
    wall time (s), for one command on ``run_dir`` (a mission of ``duration_s``)."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, *_argv(stage, duration_s, run_dir)],
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    own_kb, children_kb = (int(v) for v in proc.stderr.split()[-2:])
    return own_kb / 1024, children_kb / 1024, time.perf_counter() - t0


def peak_rss_mb(duration_s: float, run_dir: Path) -> tuple[float, float]:
    """Peak RSS (MB) and wall time (s) of one simulate run of ``duration_s``."""
    own, _, wall = stage_peak_rss_mb("simulate", duration_s, run_dir)
    return own, wall


def main() -> None:
    args = sys.argv[1:]
    stages: tuple[str, ...] = STAGES
    if "--stages" in args:
        k = args.index("--stages")
        stages = tuple(args[k + 1].split(","))
        del args[k : k + 2]
    durations = [float(a) for a in args] or [75.0, 600.0]
    print("| duration (s) | steps | stage | peak RSS (MB) | largest child (MB) | wall (s) |")
    print("|---|---|---|---|---|---|")
    for d in durations:
        with tempfile.TemporaryDirectory() as tmp:
            run = Path(tmp) / "run"
            for stage in stages:
                own, child, wall = stage_peak_rss_mb(stage, d, run)
                # Only render has children worth the name: its render workers (the others
                # fork short-lived helpers, e.g. ``uname``, whose peak is the parent's).
                kids = f"{child:.0f}" if stage == "render" else "—"
                print(
                    f"| {d:g} | {round(d * 200):,} | {stage} | {own:.0f} | {kids} | {wall:.0f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
