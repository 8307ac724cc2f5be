"""Layering (cli > stages > sim > io > core) is checked by import-linter."""

import shutil
import subprocess
import sys
from pathlib import Path


def test_import_contracts_hold():
    exe = shutil.which("lint-imports") or str(Path(sys.executable).parent / "lint-imports")
    out = subprocess.run([exe], capture_output=True, text=True, cwd=Path(__file__).parents[1])
    assert out.returncode == 0, out.stdout + out.stderr
    assert "broken" not in out.stdout.lower() or " 0 broken" in out.stdout.lower()


def test_modules_and_functions_stay_small():
    """The house plan (issue 12): modules of about 600 lines at most, functions of 80 at
    most, except the simulation's documented hot loop."""
    import ast

    root = Path(__file__).parents[1] / "capturekit"
    too_long: list[str] = []
    for path in sorted(root.rglob("*.py")):
        text = path.read_text()
        rel = path.relative_to(root.parent).as_posix()
        if len(text.splitlines()) > 650:
            too_long.append(f"{rel}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > 80 and (rel, node.name) != ("capturekit/sim/engine.py", "_hot_loop"):
                    too_long.append(f"{rel}:{node.name}: {n} lines")
    assert too_long == []
