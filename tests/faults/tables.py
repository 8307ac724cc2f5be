"""The closing tables of issue 15, from the same cases as the tests:
``python -m tests.faults.tables [--kills]`` prints the bad-input table (case, exit code,
stderr lines, run folder unchanged, the message) and, with ``--kills``, the
fault-injection matrix (stage × commit point → outcome)."""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from tests.faults.conftest import SHORT, run_cli, snapshot
from tests.faults.test_bad_inputs import PARAMS
from tests.faults.test_kill import MATRIX, consistent, kill_at


def _small_run(root: Path) -> Path:
    run = root / "base"
    for stage in ("simulate", "calibrate", "render", "measure"):
        code, err = run_cli(stage, "--run", str(run), "--quiet", *SHORT)
        assert code == 0, err
    return run


def bad_inputs(base: Path, root: Path) -> None:
    print("| case | exit | stderr lines | run folder unchanged | message |")
    print("|---|---|---|---|---|")
    for k, param in enumerate(PARAMS):
        case, no_verify = param.values
        run = root / f"case{k}"
        shutil.copytree(base, run)
        if case.mutate is not None:
            case.mutate(run)
        before = snapshot(run)
        argv = [a.replace("@", f"{run}/") for a in case.argv]
        if "--run" not in argv and argv[0] in ("measure", "render", "replay", "simulate"):
            argv[1:1] = ["--run", str(run)]
        code, err = run_cli(*(["--no-verify"] if no_verify else []), *argv)
        lines = err.strip().splitlines()
        msg = (lines[-1] if lines else "").replace(str(run), "RUN").replace("|", "/")[:110]
        same = snapshot(run) == before
        print(f"| {param.id} | {code} | {len(lines)} | {'yes' if same else 'NO'} | {msg} |")
        shutil.rmtree(run)


def kills(base: Path, root: Path) -> None:
    print("| stage | SIGKILL at | staging left | after recovery | children alive | next run |")
    print("|---|---|---|---|---|---|")
    for k, param in enumerate(MATRIX):
        stage, point, argv = param.values
        run = root / f"kill{k}"
        shutil.copytree(base, run)
        r = kill_at(run, stage, point, argv)
        code, _ = run_cli(argv[0], "--run", str(run), *argv[1:])
        consistent(run)
        print(
            f"| {stage} | {point} | {r['leftovers']} | {r['outcome']}, artifacts = manifest "
            f"| {len(r['children_alive'])} | exit {code} |"
        )
        shutil.rmtree(run)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        base = _small_run(root)
        bad_inputs(base, root)
        if "--kills" in sys.argv:
            print()
            kills(base, root)


if __name__ == "__main__":
    main()
