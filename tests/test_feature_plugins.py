"""Plugins: a feature kind and a feature algorithm from another package, found through the
entry point groups ``capturekit.features`` and ``capturekit.algorithms`` without an edit of
capturekit. The package is docs/features.md's worked example, built from its blocks by setuptools
into a temporary folder (the shared environment is not touched); a second process with
that folder on its path finds it and runs ``capturekit bench features`` with it."""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap

import pytest

from tests.conftest import REPO

PLUGIN_FILE = re.compile(
    r"<!-- plugin-file: (\S+) -->\n```\w+\n(.*?)^```", re.DOTALL | re.MULTILINE
)


def plugin_files() -> dict[str, str]:
    files = dict(PLUGIN_FILE.findall((REPO / "docs" / "features.md").read_text()))
    assert set(files) == {"pyproject.toml", "disc_marker.py", "disc.toml.part"}
    return files


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The example package built by setuptools from its pyproject.toml into a folder of its
    own: its metadata (``egg_info``: the entry points) and its module, as an installation
    would leave them (this environment's setuptools builds no wheel without ``wheel``)."""
    root = tmp_path_factory.mktemp("plugin")
    src, site = root / "src", root / "site"
    src.mkdir()
    site.mkdir()
    files = plugin_files()
    for name in ("pyproject.toml", "disc_marker.py"):
        (src / name).write_text(files[name])
    build = [sys.executable, "-c", "from setuptools import setup; setup()", "-q", "egg_info"]
    out = subprocess.run([*build, "--egg-base", str(site)], capture_output=True, text=True, cwd=src)
    assert out.returncode == 0, out.stdout + out.stderr
    shutil.copy(src / "disc_marker.py", site / "disc_marker.py")
    scenario = root / "disc.toml"
    paper = (REPO / "pipelines" / "paper2010.toml").read_text()
    scenario.write_text(paper + "\n" + files["disc.toml.part"])
    return root, site, scenario


def run_python(site, code: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(REPO)])}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env
    )


def test_the_plugin_is_found_through_its_entry_points(installed):
    _root, site, scenario = installed
    out = run_python(
        site,
        f"""
        from pathlib import Path
        from capturekit.core.spatial.mesh import target_mesh
        from capturekit.core.target.kinds import kind_names
        from capturekit.io.scenario_file import load_scenario
        from capturekit.vision.features.interface import algorithms_for
        sc = load_scenario(Path({str(scenario)!r}))
        disc = sc.target.features[1]
        paper = load_scenario()
        print(kind_names(), algorithms_for("disc_marker"), disc.kind, disc.dimensions.diameter,
              target_mesh(sc.target).n_triangles - target_mesh(paper.target).n_triangles)
        """,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("] ")[0].startswith("['body_contour', 'boom', 'disc_marker'")
    assert "['disc_centroid'] disc_marker 0.3" in out.stdout
    assert int(out.stdout.split()[-1]) > 0  # the disc is drawn


def test_capturekit_itself_has_no_such_plugin():
    """The shared environment is untouched: this process does not see the package."""
    names = {ep.name for ep in importlib.metadata.entry_points(group="capturekit.features")}
    assert "disc_marker" not in names


def test_bench_features_runs_the_plugin_algorithm(installed):
    pytest.importorskip("moderngl")
    root, site, scenario = installed
    out_json = root / "bench" / "features.json"
    out = run_python(
        site,
        f"""
        import sys
        from capturekit.cli import main
        sys.argv = ["capturekit", "bench", "features", "--scenario", {str(scenario)!r},
                    "--per-bin", "2", "--track-frames", "2", "--out", {str(out_json)!r}]
        main()
        """,
    )
    assert out.returncode == 0, out.stderr
    (study,) = json.loads(out_json.read_text())["scores"]
    assert (study["feature"], study["kind"], study["algorithm"]) == (
        "disc",
        "disc_marker",
        "disc_centroid",
    )
    ok = sum(b["ok"] for b in study["bins"])
    wrong = sum(b["wrong"] for b in study["bins"])
    # The example's centroids are the plugin's business; that it ran and measured is ours.
    assert ok - wrong >= 3  # of 10 viewpoints within 2 cm
    assert all(b["depth_rms_mm"] < 50.0 for b in study["bins"] if b["ok"] > b["wrong"] == 0)
