"""One small run folder per session (2 s mission: simulate, calibrate, render, measure),
copied for each fault or bad-input case."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from capturekit.cli import main

SHORT = ("--set", "simulation.duration_s=2")


def run_cli(*args: str) -> tuple[int, str]:
    """Exit code and stderr of one in-process command."""
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    return result.exit_code, result.stderr


def snapshot(folder: Path) -> dict[str, str]:
    """SHA-256 of every file under ``folder``, by relative path."""
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="session")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("faults") / "run"
    for stage in ("simulate", "calibrate", "render", "measure"):
        code, err = run_cli(stage, "--run", str(run), "--quiet", *SHORT)
        assert code == 0, err
    return run


@pytest.fixture
def run_copy(small_run: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(small_run, dst)
    return dst
