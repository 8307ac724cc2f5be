from __future__ import annotations

import pytest

from tests.conftest import short


@pytest.fixture(scope="session")
def image_run(tmp_path_factory):
    """A 2 s run of the paper scenario through simulate, calibrate and render (9 stereo
    pairs), shared by the stage tests that read images; each copies it before writing."""
    pytest.importorskip("moderngl")
    pytest.importorskip("dartpy")
    from capturekit.stages.calibrate import CalibrateConfig, calibrate
    from capturekit.stages.render import RenderImagesConfig, render_images
    from capturekit.stages.simulate import SimulateConfig, simulate

    sc = short(2.0)
    run = tmp_path_factory.mktemp("image_run") / "run"
    simulate(SimulateConfig(sc, run, quiet=True))
    calibrate(CalibrateConfig(sc, run, quiet=True))
    render_images(RenderImagesConfig(sc, run, quiet=True, workers=1))
    return sc, run


@pytest.fixture(scope="module")
def run(image_run, tmp_path_factory):
    """A private copy of ``image_run`` for one test module."""
    import shutil

    sc, src = image_run
    dst = tmp_path_factory.mktemp("run_copy") / "run"
    shutil.copytree(src, dst)
    return sc, dst


@pytest.fixture(scope="session")
def mission_run(tmp_path_factory):
    """``run_mission`` on a 2 s run of the paper scenario: every stage and the report
    (3 noise draws in bench vision's initial-state study); copy it before writing."""
    pytest.importorskip("moderngl")
    pytest.importorskip("dartpy")
    from capturekit.stages.run import MissionConfig, run_mission

    config = MissionConfig(
        short(2.0, "closed_loop.duration_s=3.0", "closed_loop.render_workers=1"),
        tmp_path_factory.mktemp("mission") / "run",
        quiet=True,
        workers=1,
        initial_seeds=3,
    )
    return config, run_mission(config)


@pytest.fixture
def mission_copy(mission_run, tmp_path):
    """A private copy of ``mission_run``'s folder, and the config pointing at it."""
    import shutil
    from dataclasses import replace

    config, _ = mission_run
    dst = tmp_path / "run"
    shutil.copytree(config.run_dir, dst)
    return replace(config, run_dir=dst)
