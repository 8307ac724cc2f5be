"""Peak RSS of ``capturekit simulate`` against mission length at 200 Hz:
``python -m tests.faults.bench_rss 75 600 3600`` prints one row per duration (each run in
its own process; the 3600 s one takes many minutes)."""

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
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)
sys.exit(code)
"""


def peak_rss_mb(duration_s: float, run_dir: Path) -> tuple[float, float]:
    """Peak RSS (MB) and wall time (s) of one simulate run of ``duration_s``."""
    t0 = time.perf_counter()
    argv = ["simulate", "--run", str(run_dir), "-q", "--set", f"simulation.duration_s={duration_s}"]
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, *argv], capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    return int(proc.stderr.split()[-1]) / 1024, time.perf_counter() - t0


def main() -> None:
    durations = [float(a) for a in sys.argv[1:]] or [75.0, 600.0]
    print("| duration (s) | control steps | peak RSS (MB) | wall (s) |")
    print("|---|---|---|---|")
    for d in durations:
        with tempfile.TemporaryDirectory() as tmp:
            rss, wall = peak_rss_mb(d, Path(tmp) / "run")
        print(f"| {d:g} | {round(d * 200):,} | {rss:.0f} | {wall:.0f} |", flush=True)


if __name__ == "__main__":
    main()
