"""simulate → calibrate → render → measure on a short run."""

import numpy as np
import pytest

from capturekit.errors import ArtifactError
from capturekit.io.parquet import read_table
from capturekit.io.rosbag import read_pose_series
from capturekit.stages.measure import (
    MEASUREMENTS_SCHEMA,
    MeasureConfig,
    measure,
    measurement_columns,
)
from tests.conftest import short

pytest.importorskip("moderngl")
pytest.importorskip("dartpy")
pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from capturekit.stages.calibrate import CalibrateConfig, calibrate
    from capturekit.stages.render import RenderImagesConfig, render_images
    from capturekit.stages.simulate import SimulateConfig, simulate

    sc = short(2.0)
    run = tmp_path_factory.mktemp("measure") / "run"
    simulate(SimulateConfig(sc, run, quiet=True))
    calibrate(CalibrateConfig(sc, run, quiet=True))
    render_images(RenderImagesConfig(sc, run, quiet=True, workers=1))
    return sc, run


@pytest.mark.parametrize("algorithm", ["paper", "subpixel"])
def test_measurements_table_and_vision_bag(run, algorithm):
    sc, run_dir = run
    res = measure(MeasureConfig(sc, run_dir, algorithm, quiet=True))
    assert res.frames == 9 and res.ok == 9
    cols, meta = read_table(run_dir / "measurements.parquet", MEASUREMENTS_SCHEMA)
    assert meta["algorithm"] == algorithm
    assert list(cols) == [s.name for s in measurement_columns()]
    np.testing.assert_array_equal(cols["available_ns"] - cols["stamp_ns"], 500_000_000)
    assert set(cols["status"]) == {"ok"}
    assert (cols["ms_total"] > 0).all()
    vision = read_pose_series(run_dir / "vision.bag", "/vision/target_pose")
    truth = read_pose_series(run_dir / "vision.bag", "/truth/target_pose")
    np.testing.assert_array_equal(vision.stamps_ns, truth.stamps_ns)
    assert vision.frame_id == truth.frame_id == "r1"
    err = np.abs(vision.positions_xyz - truth.positions_xyz).max()
    assert err < (0.06 if algorithm == "paper" else 0.012)
    np.testing.assert_allclose(vision.positions_xyz[:, 0], cols["r1_r2_position_x"])


def test_missing_calibration_is_a_clear_error(run, tmp_path):
    import shutil

    sc, run_dir = run
    other = tmp_path / "run"
    shutil.copytree(run_dir, other)
    (other / "calibration.json").unlink()
    with pytest.raises(ArtifactError, match="calibration.json"):
        measure(MeasureConfig(sc, other, "subpixel", quiet=True))
