"""The Python examples of README.md and docs/*.md run as written.

README's examples read the run folder ``data/runs/paper2010`` of the current directory:
they run in a folder that holds a short run there (simulate, calibrate, render). The docs'
examples that name a ``scenario`` and a ``run_dir`` get a short scenario and a copy of it.
"""

from __future__ import annotations

import re
import shutil

import pytest

from tests.conftest import REPO, short

pytest.importorskip("dartpy")
pytest.importorskip("moderngl")

PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```", re.DOTALL | re.MULTILINE)

# Examples that are parts of a larger program: compiled, not run.
FRAGMENTS = {
    ("docs/capture.md", 0): "the factories the closed loop hands to Simulator",
    ("docs/report.md", 0): "one entry of capturekit.stages.run.STAGES",
    ("docs/features.md", 0): "a plugin's module, built and run by tests/test_feature_plugins.py",
}


def _examples() -> list[tuple[str, int, str]]:
    out = []
    for path in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        name = path.relative_to(REPO).as_posix()
        for index, source in enumerate(PYTHON_BLOCK.findall(path.read_text())):
            out.append((name, index, source))
    return out


EXAMPLES = _examples()
RUNNABLE = [e for e in EXAMPLES if (e[0], e[1]) not in FRAGMENTS]


def _id(example: tuple[str, int, str]) -> str:
    return f"{example[0]}#{example[1]}"


def test_the_examples_are_found():
    assert len([e for e in EXAMPLES if e[0] == "README.md"]) >= 2
    assert {(name, index) for name, index, _ in EXAMPLES} >= set(FRAGMENTS)


@pytest.mark.parametrize("example", EXAMPLES, ids=_id)
def test_every_example_compiles(example):
    name, index, source = example
    compile(source, f"{name}#{index}", "exec")


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A folder whose ``data/runs/paper2010`` holds a 2 s run with its images."""
    from capturekit.stages.calibrate import CalibrateConfig, calibrate
    from capturekit.stages.render import RenderImagesConfig, render_images
    from capturekit.stages.simulate import SimulateConfig, simulate

    folder = tmp_path_factory.mktemp("readme")
    run = folder / "data" / "runs" / "paper2010"
    sc = short(2.0)
    simulate(SimulateConfig(sc, run, quiet=True))
    calibrate(CalibrateConfig(sc, run, quiet=True))
    render_images(RenderImagesConfig(sc, run, quiet=True, workers=1))
    return folder


@pytest.mark.parametrize("example", RUNNABLE, ids=_id)
def test_every_example_runs(example, workdir, tmp_path, monkeypatch):
    name, index, source = example
    run_dir = tmp_path / "run"
    shutil.copytree(workdir / "data" / "runs" / "paper2010", run_dir)
    monkeypatch.chdir(workdir)
    namespace = {
        "__name__": "__example__",
        "scenario": short(2.0, "closed_loop.duration_s=2.0", "closed_loop.render_workers=1"),
        "run_dir": run_dir,
    }
    exec(compile(source, f"{name}#{index}", "exec"), namespace)
    if name == "docs/closed-loop-schema.md":
        # The schema's NEES is that of the 6-dof pose.
        assert namespace["result"].events.nees.dof == 6
