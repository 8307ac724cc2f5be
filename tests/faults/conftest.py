"""One small run folder per session (2 s mission: simulate, calibrate, render, measure,
pictures, bench vision without its noise study, report), copied for each fault or
bad-input case."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from capturekit.cli import main

SHORT = ("--set", "simulation.duration_s=2")
STAGES = (
    ("simulate", *SHORT),
    ("calibrate", *SHORT),
    ("render", *SHORT),
    ("measure", *SHORT),
    ("pictures", *SHORT),
    ("bench", "vision", "--initial-seeds", "0", *SHORT),
    ("report",),
)
"""The commands that make the small run folder, in order."""
IMPORT = (
    "import",
    "@images",
    "--left",
    "/camera/left/image_raw",
    "--right",
    "/camera/right/image_raw",
    "--camera-info",
    "/camera/left/camera_info,/camera/right/camera_info",
)
"""``capturekit import`` of the small run's own images bag (``@``: the run folder)."""
IMPORTED = "imported"
"""The run folder, inside a copy of the small run, that ``IMPORT`` makes."""


def run_cli(*args: str) -> tuple[int, str]:
    """Exit code and stderr of one in-process command."""
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    return result.exit_code, result.stderr


def make_small_run(run: Path) -> Path:
    """The small run folder at ``run``: every command of ``STAGES``."""
    for argv in STAGES:
        code, err = run_cli(*argv, "--run", str(run), "--quiet")
        assert code == 0, err
    return run


def import_into(run: Path, folder: str = IMPORTED) -> Path:
    """``IMPORT`` of ``run``'s images into ``run/folder``; the imported run folder."""
    argv = [a.replace("@", f"{run}/") for a in IMPORT]
    code, err = run_cli(*argv, "--run", str(run / folder), "--quiet")
    assert code == 0, err
    return run / folder


def snapshot(folder: Path) -> dict[str, str]:
    """SHA-256 of every file under ``folder``, by relative path."""
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="session")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_small_run(tmp_path_factory.mktemp("faults") / "run")


@pytest.fixture
def run_copy(small_run: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(small_run, dst)
    return dst
