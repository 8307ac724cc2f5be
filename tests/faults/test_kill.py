"""Fault injection: SIGKILL at every commit point of the stages that stage their outputs
(``CAPTUREKIT_KILL_AT``): measure, render, pictures, bench vision, report and import.
After each kill, recovery leaves every artifact matching the manifest — the old outputs
and entry (rolled back) or the new ones (rolled forward) — no staging leftovers and no
live child process; the next run then completes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path

import pytest

from capturekit.io.atomic import FAULT_ENV, commit_points, recover_run_folder
from capturekit.io.manifest import read_manifest, sha256_file
from tests.faults.conftest import IMPORT, IMPORTED, SHORT, import_into, run_cli


@dataclass(frozen=True)
class Killed:
    """A stage killed at its commit points: ``stage`` names its staging folder (and
    ``STAGE:POINT``), ``entry`` the manifest entry compared before and after (the stage's
    own by default), ``argv`` the command; ``imported`` runs it in a run folder made by
    ``capturekit import`` inside the copy, ``@`` in ``argv`` standing for the copy."""

    stage: str
    argv: tuple[str, ...]
    outputs: tuple[str, ...]
    entry: str = ""
    imported: bool = False
    fast: tuple[str, ...] = ()  # the points run in the default suite; the others are slow

    @property
    def entry_name(self) -> str:
        return self.entry or self.stage

    def points(self) -> list[str]:
        extra = ["working"] if self.stage == "render" else []
        return [*commit_points(list(self.outputs)), *extra]


ALL = ("staged", "journal", "manifest")
KILLED = (
    Killed(
        "measure",
        ("measure", "-q", *SHORT, "--algorithm", "paper"),
        ("measurements.parquet", "vision"),
        fast=(*ALL, "rename:measurements.parquet", "rename:vision"),
    ),
    Killed(
        # render's points take ~10 s each: two in the default suite, the others slow
        "render",
        ("render", "-q", *SHORT, "--set", "scenario.seed=7", "--png", "0", "--workers", "2"),
        (
            "images",
            "frames.parquet",
            "png/frame00000_left_clean.png",
            "png/frame00000_left_noisy.png",
        ),
        fast=("staged", "rename:images"),
    ),
    Killed(
        "pictures",
        ("pictures", "-q", *SHORT, "--frame", "1"),
        ("figures",),
        fast=("staged", "rename:figures"),
    ),
    Killed(
        "bench_vision",
        ("bench", "vision", "-q", *SHORT, "--initial-seeds", "0", "--algorithm", "paper"),
        ("bench/vision.md", "bench/vision.csv"),
        fast=("journal", "rename:bench/vision.md"),
    ),
    Killed("report", ("report", "-q"), ("report",), fast=("staged", "rename:report")),
    Killed(
        "import",
        (*IMPORT, "-q", "--set", "scenario.seed=3"),  # a new scenario.toml
        ("images", "frames.parquet", "calibration.json", "scenario.toml"),
        entry="render",
        imported=True,
        fast=("staged", "rename:frames.parquet"),
    ),
)
MEASURE_ARGS = KILLED[0].argv
MATRIX = [
    pytest.param(
        k,
        p,
        id=f"{k.stage}-{p}",
        marks=() if p in k.fast else pytest.mark.slow,
    )
    for k in KILLED
    for p in k.points()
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


def folder_of(killed: Killed, copy: Path) -> Path:
    """The run folder ``killed`` runs in: the copy, or the one imported into it (made by
    the first call)."""
    if not killed.imported:
        return copy
    return copy / IMPORTED if (copy / IMPORTED).exists() else import_into(copy)


def kill_at(copy: Path, killed: Killed, point: str) -> dict[str, object]:
    """Run the stage in a child process that SIGKILLs itself at ``point``; then recover.
    Returns the outcome: which version the manifest holds after recovery."""
    run = folder_of(killed, copy)
    old = json.loads((run / "manifest.json").read_text())["stages"][killed.entry_name]
    tag = f"CAPTUREKIT_TEST_TAG={uuid.uuid4().hex}"
    env = {**os.environ, FAULT_ENV: f"{killed.stage}:{point}", "CAPTUREKIT_TEST_TAG": tag}
    code = "from capturekit.cli import main; main()"
    argv = [a.replace("@", f"{copy}/") for a in killed.argv]
    proc = subprocess.run(
        [sys.executable, "-c", code, *argv, "--run", str(run)],
        env=env,
        capture_output=True,
        timeout=180,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    leftovers = sorted(p.name for p in run.iterdir() if p.name.startswith(".staging-"))
    recover_run_folder(run)
    consistent(run)
    new = read_manifest(run)["stages"][killed.entry_name]
    return {
        "run": run,
        "leftovers": len(leftovers),
        "outcome": "rolled back" if new == old else "rolled forward",
        "children_alive": _processes_with(tag),
    }


def rerun(copy: Path, killed: Killed, run: Path) -> tuple[int, str]:
    """The killed command again, in process."""
    argv = [a.replace("@", f"{copy}/") for a in killed.argv]
    return run_cli(*argv, "--run", str(run))


@pytest.mark.parametrize(("killed", "point"), MATRIX)
def test_kill_at_commit_point(killed: Killed, point: str, run_copy: Path) -> None:
    result = kill_at(run_copy, killed, point)
    expected = "rolled back" if point in ("staged", "working") else "rolled forward"
    assert result["outcome"] == expected
    assert result["leftovers"] == 1
    assert result["children_alive"] == []
    run = result["run"]
    assert isinstance(run, Path)
    code, err = rerun(run_copy, killed, run)
    assert code == 0, err
    consistent(run)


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


def test_import_commits_its_entries_together(run_copy: Path) -> None:
    """import records render, calibrate and simulate in one commit: killed before its
    journal, the old scenario.toml and entries stay; after it, the new ones are there."""
    killed = KILLED[-1]
    run = folder_of(killed, run_copy)
    old = read_manifest(run)["stages"]
    kill_at(run_copy, killed, "staged")
    assert read_manifest(run)["stages"] == old
    kill_at(run_copy, killed, "journal")
    new = read_manifest(run)["stages"]
    for entry, name in (("simulate", "scenario.toml"), ("render", "frames.parquet")):
        assert new[entry]["artifacts"][name] != old[entry]["artifacts"][name], entry
    assert "seed = 3" in (run / "scenario.toml").read_text()
