"""``capturekit campaign``, ``campaign-report`` and ``bench campaign`` as a user meets them."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from click.testing import CliRunner

from capturekit.cli import main
from tests.conftest import REPO
from tests.stages.test_campaign import write_campaign


def run_cli(args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "capturekit.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )


def test_the_commands_document_their_options():
    runner = CliRunner()
    text = runner.invoke(main, ["campaign", "--help"]).output
    for option in ("--out", "--runs", "--executor", "--scheduler", "--workers", "--rerun"):
        assert option in text, option
    assert "--quiet" in text and "local|dask" in text
    assert "DIR/report.md" in runner.invoke(main, ["campaign-report", "--help"]).output
    assert "--workers" in runner.invoke(main, ["bench", "campaign", "--help"]).output


@pytest.mark.parametrize(
    ("text", "extra", "fragment"),
    [
        ("[campaign\n", [], "malformed TOML"),
        ("[campaign]\nname='x'\nscenario='nowhere.toml'\n", [], "nowhere.toml: file not found"),
        (None, ["--set", "target.colour=1"], "target.colour: unknown key"),
        (None, ["--scheduler", "tcp://127.0.0.1:1"], "--scheduler needs --executor dask"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, text, extra, fragment):
    path = tmp_path / "c.toml"
    if text is None:
        path = write_campaign(tmp_path, runs=1)
    else:
        path.write_text(text)
    out = run_cli(["campaign", str(path), "--out", str(tmp_path / "out"), "-q", *extra], tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], out.stderr
    assert not (tmp_path / "out" / "summary").exists()


def test_campaign_then_rerun_then_report(tmp_path):
    pytest.importorskip("dartpy")
    path = write_campaign(tmp_path, runs=2)
    out = tmp_path / "out"
    res = run_cli(["campaign", str(path), "--out", str(out), "-q"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "2 run (2 ok, 0 with an error)" in res.stdout
    assert "95 % Wilson" in res.stdout and str(out / "report.md") in res.stdout
    res = run_cli(["campaign", str(path), "--out", str(out), "--rerun", "1", "-q"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "rerun 1: status ok, identical to the recorded run" in res.stdout
    assert "equivalent: capturekit replay --run" in res.stdout
    res = run_cli(["campaign-report", str(out), "-q"], tmp_path)
    assert res.returncode == 0 and "success: 0/2" in res.stdout, res.stderr
    res = run_cli(["campaign-report", str(tmp_path), "-q"], tmp_path)
    assert res.returncode == 2 and "not a campaign folder" in res.stderr
