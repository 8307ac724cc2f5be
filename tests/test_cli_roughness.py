"""The command line's small roughnesses (issue 16): a bad --set value names --set KEY,
measure does not create a missing run folder, other libraries' INFO lines stay off stderr."""

import pytest

from tests.test_cli import run_cli


def test_a_bad_set_value_names_the_option_not_the_file(tmp_path):
    out = run_cli(
        ["simulate", "-q", "--run", str(tmp_path / "r"), "--set", "simulation.epoch_utc=3"],
        tmp_path,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == (
        "capturekit: error: --set simulation.epoch_utc: expected a string, got 3"
    )
    # A whole table given with --set: the option, then the key inside it.
    out = run_cli(["simulate", "-q", "--set", "orbit={colour=1}"], tmp_path)
    assert out.stderr.strip().startswith("capturekit: error: --set orbit: orbit.colour: unknown")
    # A bad value in the file itself is still the file's.
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nname = 3\n")
    out = run_cli(["simulate", "-q", "--scenario", str(bad)], tmp_path)
    assert out.returncode == 2 and f"{bad}: " in out.stderr


def test_measure_does_not_create_a_missing_run_folder(tmp_path):
    missing = tmp_path / "typo"
    out = run_cli(["measure", "-q", "--run", str(missing)], tmp_path)
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert f"{missing}/" in out.stderr and "not found" in out.stderr
    assert not missing.exists()


def test_other_libraries_info_lines_stay_off_stderr(tmp_path):
    pytest.importorskip("dartpy")
    pytest.importorskip("numexpr")  # the library that said "NumExpr defaulting to N threads"
    out = run_cli(
        ["simulate", "--run", str(tmp_path / "r"), "--set", "simulation.duration_s=0.2"],
        tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert "NumExpr" not in out.stderr
    assert "capturekit: simulated 0.2 s" in out.stderr  # capturekit's own INFO still there


def test_export_urdf_and_import_from_the_command_line(tmp_path):
    out = run_cli(["export", "urdf", "-q", "--out", str(tmp_path / "urdf")], tmp_path)
    assert out.returncode == 0, out.stderr
    assert sorted(p.name for p in (tmp_path / "urdf").iterdir()) == ["chaser.urdf", "target.urdf"]
    assert '<robot name="chaser">' in (tmp_path / "urdf" / "chaser.urdf").read_text()
    args = ["--left", "/l", "--right", "/r", "--run", str(tmp_path / "run")]
    out = run_cli(["import", "-q", str(tmp_path / "none.bag"), *args], tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip() == f"capturekit: error: {tmp_path / 'none.bag'}: recording not found"
    assert not (tmp_path / "run").exists()
    out = run_cli(["import", "-q", "x.bag", *args, "--camera-info", "/only-one"], tmp_path)
    assert out.returncode == 2 and "expected LEFT,RIGHT topics" in out.stderr
