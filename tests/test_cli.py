"""The command line as a user meets it: help, errors, exit codes."""

import os
import subprocess
import sys

import pytest
from click.testing import CliRunner

from capturekit.cli import main

HEAVY = ("dartpy", "numpy", "scipy", "pyarrow", "rosbags", "cv2", "pandas", "matplotlib")


def test_help_imports_nothing_heavy():
    code = (
        "import sys; from capturekit.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        f"print([m for m in {HEAVY!r} if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_every_stage_has_the_common_options():
    runner = CliRunner()
    for args in (["simulate"], ["bench", "sim"]):
        text = runner.invoke(main, [*args, "--help"]).output
        for option in ("--scenario", "--set", "--quiet"):
            assert option in text, (args, option)


def run_cli(args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "capturekit.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": os.getcwd()},
    )


@pytest.mark.parametrize(
    ("make_args", "fragment"),
    [
        (lambda d: ["--scenario", str(d / "bad.toml")], "bad.toml: malformed TOML"),
        (lambda d: ["--set", "orbit.colour=1"], "--set orbit.colour: unknown key"),
        (
            lambda d: ["--set", "target.mass=-3"],
            "--set target.mass: expected a value > 0.0, got -3",
        ),
        (
            lambda d: ["--scenario", str(d / "missing.toml")],
            "missing.toml: scenario file not found",
        ),
        (lambda d: ["--run", str(d / "blocker" / "run")], "run folder is not writable"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, make_args, fragment):
    (tmp_path / "bad.toml").write_text("[orbit\n")
    (tmp_path / "blocker").write_text("a file, not a folder")
    run = tmp_path / "existing"
    run.mkdir()
    (run / "truth.parquet").write_bytes(b"previous artifact")
    args = make_args(tmp_path)
    if "--run" not in args:
        args += ["--run", str(run)]
    out = run_cli(["simulate", "-q", *args], tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], out.stderr
    assert "Traceback" not in out.stderr
    assert sorted(p.name for p in run.iterdir()) == ["truth.parquet"]
    assert (run / "truth.parquet").read_bytes() == b"previous artifact"


def test_simulate_short_run(tmp_path):
    pytest.importorskip("dartpy")
    out = run_cli(
        ["simulate", "-q", "--run", str(tmp_path / "r"), "--set", "simulation.duration_s=0.2"],
        tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert "41 steps" not in out.stdout and "40 steps" in out.stdout
    assert (tmp_path / "r" / "truth.parquet").exists()
    assert out.stderr == ""


@pytest.mark.parametrize(
    ("make_args", "fragment"),
    [
        (lambda d: ["report", "--run", str(d / "missing")], "missing: run folder not found"),
        (lambda d: ["report", "--run", str(d / "empty")], "empty: not a run folder"),
        (lambda d: ["report", "--run", str(d / "a-file")], "a-file: not a folder"),
        (
            lambda d: ["report", "--compare", str(d / "empty"), str(d / "missing")],
            "empty: not a run folder",
        ),
        (lambda d: ["run", "--run", str(d / "new"), "--set", "orbit.colour=1"], "orbit.colour"),
    ],
)
def test_bad_run_folder_is_one_line_exit_2(tmp_path, make_args, fragment):
    (tmp_path / "empty").mkdir()
    (tmp_path / "a-file").write_text("not a folder")
    out = run_cli(make_args(tmp_path), tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "new").exists()
    assert sorted(p.name for p in (tmp_path / "empty").iterdir()) == []


def test_run_and_report_options():
    runner = CliRunner()
    text = runner.invoke(main, ["run", "--help"]).output
    for option in ("--run", "--scenario", "--set", "--quiet", "--force"):
        assert option in text, option
    text = runner.invoke(main, ["report", "--help"]).output
    for option in ("--run", "--compare", "--out"):
        assert option in text, option
    out = runner.invoke(main, ["report", "--run", "a", "--compare", "b", "c"])
    assert out.exit_code == 2 and "either --run or --compare" in out.output
