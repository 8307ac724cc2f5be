"""Fault injection: SIGKILL at every commit point of ``measure`` and ``render``
(``CAPTUREKIT_KILL_AT``). After each kill, recovery leaves every artifact matching the
manifest — the old outputs and entry (rolled back) or the new ones (rolled forward) —
no staging leftovers and no live child process; the next run then completes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from capturekit.io.atomic import FAULT_ENV, commit_points, recover_run_folder
from capturekit.io.manifest import read_manifest, sha256_file
from tests.faults.conftest import SHORT, run_cli

MEASURE_OUTPUTS = ["measurements.parquet", "vision"]
RENDER_OUTPUTS = [
    "images",
    "frames.parquet",
    "png/frame00000_left_clean.png",
    "png/frame00000_left_noisy.png",
]
MEASURE_ARGS = ("measure", "-q", *SHORT, "--algorithm", "paper")
RENDER_ARGS = ("render", "-q", *SHORT, "--set", "scenario.seed=7", "--png", "0", "--workers", "2")
# render's points take ~10 s each: two in the default suite, the others marked slow
_FAST_RENDER = ("staged", "rename:images")
MATRIX = [
    pytest.param("measure", p, MEASURE_ARGS, id=f"measure-{p}")
    for p in commit_points(MEASURE_OUTPUTS)
] + [
    pytest.param(
        "render",
        p,
        RENDER_ARGS,
        id=f"render-{p}",
        marks=() if p in _FAST_RENDER else pytest.mark.slow,
    )
    for p in [*commit_points(RENDER_OUTPUTS), "working"]
]


def _processes_with(tag: str) -> list[int]:
    """Live processes whose environment holds ``tag`` (the killed stage's children)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if tag.encode() in (entry / "environ").read_bytes():
                found.append(int(entry.name))
        except OSError:
            continue
    return found


def consistent(run: Path) -> None:
    """Every file the manifest records has its recorded SHA-256, and nothing is staged."""
    manifest = read_manifest(run)
    for stage, entry in manifest["stages"].items():
        for name, value in entry["artifacts"].items():
            assert sha256_file(run / name) == value["sha256"], f"{stage}: {name}"
    assert not [p.name for p in run.iterdir() if p.name.startswith(".")]


def kill_at(run: Path, stage: str, point: str, argv: tuple[str, ...]) -> dict[str, object]:
    """Run the stage in a child process that SIGKILLs itself at ``point``; then recover.
    Returns the outcome: which version the manifest holds after recovery."""
    old = json.loads((run / "manifest.json").read_text())["stages"][stage]
    tag = f"CAPTUREKIT_TEST_TAG={uuid.uuid4().hex}"
    env = {**os.environ, FAULT_ENV: f"{stage}:{point}", "CAPTUREKIT_TEST_TAG": tag}
    code = "from capturekit.cli import main; main()"
    proc = subprocess.run(
        [sys.executable, "-c", code, argv[0], "--run", str(run), *argv[1:]],
        env=env,
        capture_output=True,
        timeout=120,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    leftovers = sorted(p.name for p in run.iterdir() if p.name.startswith(".staging-"))
    recover_run_folder(run)
    consistent(run)
    new = read_manifest(run)["stages"][stage]
    return {
        "leftovers": len(leftovers),
        "outcome": "rolled back" if new == old else "rolled forward",
        "children_alive": _processes_with(tag),
    }


@pytest.mark.parametrize(("stage", "point", "argv"), MATRIX)
def test_kill_at_commit_point(
    stage: str, point: str, argv: tuple[str, ...], run_copy: Path
) -> None:
    result = kill_at(run_copy, stage, point, argv)
    expected = "rolled back" if point in ("staged", "working") else "rolled forward"
    assert result["outcome"] == expected
    assert result["leftovers"] == 1
    assert result["children_alive"] == []
    code, err = run_cli(argv[0], "--run", str(run_copy), *argv[1:])
    assert code == 0, err
    consistent(run_copy)


def test_another_stage_finishes_a_killed_commit(run_copy: Path) -> None:
    """Not only ``run``: any stage recovers what a killed predecessor left."""
    env = {**os.environ, FAULT_ENV: "measure:journal"}
    code = "from capturekit.cli import main; main()"
    argv = [sys.executable, "-c", code, "measure", "--run", str(run_copy), *MEASURE_ARGS[1:]]
    proc = subprocess.run(argv, env=env, capture_output=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL
    assert [p for p in run_copy.iterdir() if p.name.startswith(".staging-measure-")]
    exit_code, err = run_cli("simulate", "--run", str(run_copy), "-q", *SHORT)
    assert exit_code == 0, err
    assert "recovered" in err
    consistent(run_copy)
    assert read_manifest(run_copy)["stages"]["measure"]["algorithm"] == "paper"
