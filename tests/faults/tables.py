"""The closing tables of issue 15, from the same cases as the tests:
``python -m tests.faults.tables [--kills]`` prints the bad-input table (case, exit code,
stderr lines, run folder unchanged, the message) and, with ``--kills``, the
fault-injection matrix (stage × commit point → outcome)."""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from tests.faults.conftest import make_small_run, run_cli, snapshot
from tests.faults.test_bad_inputs import PARAMS, command_line
from tests.faults.test_kill import MATRIX, consistent, kill_at, rerun


def _small_run(root: Path) -> Path:
    return make_small_run(root / "base")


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
        code, err = run_cli(*command_line(case, run, no_verify))
        lines = err.strip().splitlines()
        msg = (lines[-1] if lines else "").replace(str(run), "RUN").replace("|", "/")[:110]
        same = snapshot(run) == before
        print(f"| {param.id} | {code} | {len(lines)} | {'yes' if same else 'NO'} | {msg} |")
        shutil.rmtree(run)


def kills(base: Path, root: Path) -> None:
    print("| stage | SIGKILL at | staging left | after recovery | children alive | next run |")
    print("|---|---|---|---|---|---|")
    for k, param in enumerate(MATRIX):
        killed, point = param.values
        copy = root / f"kill{k}"
        shutil.copytree(base, copy)
        r = kill_at(copy, killed, point)
        run = r["run"]
        assert isinstance(run, Path)
        code, _ = rerun(copy, killed, run)
        consistent(run)
        print(
            f"| {killed.stage} | {point} | {r['leftovers']} | {r['outcome']}, artifacts = "
            f"manifest | {len(r['children_alive'])} | exit {code} |"
        )
        shutil.rmtree(copy)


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
