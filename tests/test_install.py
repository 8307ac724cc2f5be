"""The package as a user installs it: a wheel built from the sources, installed into a
folder of its own and run from elsewhere, away from the checkout's pipelines/ and data/."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pyarrow.parquet as pq
import pytest

REPO = Path(__file__).resolve().parents[1]


def _copy_sources(dest: Path) -> None:
    """What a build reads, without the run outputs under data/ or the caches: building in a
    copy leaves no build/ or egg-info in the checkout."""
    dest.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, dest / name)
    shutil.copytree(
        REPO / "capturekit",
        dest / "capturekit",
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"),
    )
    shutil.copytree(REPO / "pipelines", dest / "pipelines")
    (dest / "data").mkdir()
    for path in (REPO / "data").iterdir():
        if path.is_file():  # data/runs/, data/bench/, data/campaigns/ are outputs
            shutil.copy2(path, dest / "data" / path.name)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("wheel")
    _copy_sources(root / "src")
    # Build isolation fetches the build backend pyproject.toml requires from the index.
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(root / "dist"), "."],
        cwd=root / "src",
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    (built,) = (root / "dist").glob("capturekit-*.whl")
    return built


@pytest.fixture(scope="module")
def site(wheel: Path) -> Path:
    target = wheel.parents[1] / "site"
    out = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--target", str(target), str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return target


def _installed_env(site: Path) -> dict[str, str]:
    # Only the installed copy on the path: the checkout (the suite's PYTHONPATH or an
    # editable install) comes after it, so a file the wheel lacks cannot be found there.
    return {**os.environ, "PYTHONPATH": str(site)}


def _elsewhere(site: Path) -> Path:
    folder = site.parent / "elsewhere"
    folder.mkdir(exist_ok=True)
    return folder


def test_the_wheel_carries_every_module_and_the_shipped_files(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
    modules = {p.relative_to(REPO).as_posix() for p in (REPO / "capturekit").rglob("*.py")}
    assert modules - names == set(), "add the missing package to [tool.setuptools] packages"
    scenarios = {f"capturekit/pipelines/{p.name}" for p in (REPO / "pipelines").glob("*.toml")}
    assert "capturekit/pipelines/paper2010.toml" in scenarios
    assert scenarios <= names
    assert "capturekit/data/paper2010-published.toml" in names
    assert "capturekit/py.typed" in names
    # Outputs and notes of data/ stay out of the wheel.
    assert not [n for n in names if n.startswith("capturekit/data/") and n.endswith(".parquet")]
    assert "capturekit/data/README.md" not in names


def test_the_installed_package_finds_its_files_inside_itself(site: Path) -> None:
    code = (
        "import capturekit\n"
        "from capturekit.io.scenario_file import default_scenario_path\n"
        "from capturekit.io.campaign import default_campaign_path, read_campaign\n"
        "from capturekit.io.published import PUBLISHED, read_published\n"
        "_, base = read_campaign(default_campaign_path())\n"
        "read_published()\n"
        "for p in (capturekit.__file__, default_scenario_path(), base, PUBLISHED):\n"
        "    print(p)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=_elsewhere(site),
        env=_installed_env(site),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    package, scenario, base, published = (Path(s) for s in out.stdout.split())
    installed = (site / "capturekit").resolve()
    assert package.resolve() == installed / "__init__.py"
    assert scenario.resolve() == installed / "pipelines" / "paper2010.toml"
    assert base.resolve() == scenario.resolve()
    assert published.resolve() == installed / "data" / "paper2010-published.toml"


def test_the_installed_command_simulates_from_any_folder(site: Path) -> None:
    elsewhere = _elsewhere(site)
    env = _installed_env(site)
    script = site / "bin" / "capturekit"
    help_out = subprocess.run(
        [str(script), "--help"], cwd=elsewhere, env=env, capture_output=True, text=True
    )
    assert help_out.returncode == 0, help_out.stderr
    assert "simulate" in help_out.stdout
    run = elsewhere / "run"
    args = ["simulate", "--run", str(run), "--set", "simulation.duration_s=0.5", "--quiet"]
    out = subprocess.run(
        [sys.executable, "-m", "capturekit.cli", *args],
        cwd=elsewhere,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    truth = pq.read_table(run / "truth.parquet")
    assert truth.num_rows > 1
    assert (run / "truth").is_dir()
    # The resolved scenario is the installed paper scenario with the override applied.
    assert "duration_s = 0.5" in (run / "scenario.toml").read_text()
