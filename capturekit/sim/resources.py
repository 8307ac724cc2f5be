"""The memory a simulation needs, checked against the machine's before any work."""

from __future__ import annotations

from capturekit.errors import ScenarioError

BYTES_PER_STEP = 6_100
"""Peak memory per control step of a simulation: the run log, the truth table and its
writers. Measured: ``/usr/bin/time -v capturekit simulate`` at 200 Hz, 20 s against 80 s,
235 MB against 308 MB of peak RSS, 73 MB for 12,000 steps."""
MEMORY_SHARE = 0.8
"""The share of the machine's available memory one simulation may plan to use."""


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (Linux), or None where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_resources(n_steps: int, available: int | None = None) -> None:
    """ScenarioError before any work where ``n_steps`` control steps would need more
    memory than the machine has available (each key is in range, their product is not)."""
    available = available_memory_bytes() if available is None else available
    need = n_steps * BYTES_PER_STEP
    if available is not None and need > MEMORY_SHARE * available:
        raise ScenarioError(
            f"simulation.duration_s × simulation.control_rate_hz: {n_steps:,} control steps "
            f"need about {need / 1e9:.1f} GB, more than {MEMORY_SHARE:.0%} of the "
            f"{available / 1e9:.1f} GB available; shorten the run or lower the rate"
        )
