"""Lens distortion end to end: calibrated, recorded, and undistorted before measuring."""

import json

import numpy as np
import pytest

from capturekit.io.calibration import read_calibration
from capturekit.io.parquet import read_table
from capturekit.stages.measure import MEASUREMENTS_SCHEMA, MeasureConfig, measure
from tests.conftest import short

pytest.importorskip("moderngl")
pytest.importorskip("dartpy")
pytest.importorskip("cv2")

DIST = (-0.08, 0.02, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def distorted_run(tmp_path_factory):
    """A 1 s run (5 stereo pairs) of the paper scenario with a distorting lens."""
    from capturekit.stages.calibrate import CalibrateConfig, calibrate
    from capturekit.stages.render import RenderImagesConfig, render_images
    from capturekit.stages.simulate import SimulateConfig, simulate

    sc = short(1.0, f"cameras.distortion=[{', '.join(map(str, DIST))}]")
    run = tmp_path_factory.mktemp("distorted_run") / "run"
    simulate(SimulateConfig(sc, run, quiet=True))
    calibrate(CalibrateConfig(sc, run, quiet=True))
    render_images(RenderImagesConfig(sc, run, quiet=True, workers=1))
    return sc, run


def test_calibration_recovers_the_distortion(distorted_run):
    _, run = distorted_run
    calib = read_calibration(run / "calibration.json")
    data = json.loads((run / "calibration.json").read_text())
    for side, dist in (("left", calib.dist_left), ("right", calib.dist_right)):
        assert data["intrinsics"][side]["dist"] == dist.tolist()
        assert abs(dist[0] - DIST[0]) < 0.01, dist  # k1 (k2 trades off against it)
        assert dist[4] == 0.0  # k3 fixed
        assert np.abs(dist[2:4]).max() < 5e-4  # p1, p2
        assert data["errors"][side]["focal_rel_error"] < 1e-3
    assert max(calib.left_rms_px, calib.right_rms_px, calib.stereo_rms_px) < 0.1


def _r2_errors(run, all_ok=True):
    """R1→R2 position errors of the ok frames, and how many frames were not ok."""
    cols, _ = read_table(run / "measurements.parquet", MEASUREMENTS_SCHEMA)
    truth, _ = read_table(run / "frames.parquet", "capturekit.frames/1")
    ok = np.asarray(cols["status"]) == "ok"
    if all_ok:
        assert ok.all()
    m = np.column_stack([cols[f"r1_r2_position_{c}"] for c in "xyz"])
    t = np.column_stack([truth[f"r1_r2_position_{c}"] for c in "xyz"])
    return np.linalg.norm(m - t, axis=1)[ok], int((~ok).sum())


def test_measure_undistorts_the_images(distorted_run, tmp_path, monkeypatch):
    import shutil

    from capturekit.io.verify import NO_VERIFY_ENV

    sc, src = distorted_run
    run = tmp_path / "run"
    shutil.copytree(src, run)
    res = measure(MeasureConfig(sc, run, "subpixel", quiet=True))
    assert res.frames == res.ok == 5
    err, _ = _r2_errors(run)
    assert err.max() < 0.015, err
    # Without the undistortion (the calibration's lens model dropped) it is clearly worse.
    path = run / "calibration.json"
    data = json.loads(path.read_text())
    for side in ("left", "right"):
        data["intrinsics"][side]["dist"] = [0.0] * 5
    path.write_text(json.dumps(data))
    # The calibration is edited on purpose: its checksum no longer matches the manifest.
    monkeypatch.setenv(NO_VERIFY_ENV, "1")
    measure(MeasureConfig(sc, run, "subpixel", quiet=True))
    raw, rejected = _r2_errors(run, all_ok=False)
    worst = raw.max() if raw.size else float("nan")
    print(f"R1→R2 error, undistorted: max {err.max():.4f} m; not: max {worst:.4f} m")
    # The distorted corners are either measured clearly worse or fail the model check.
    assert rejected > 0 or worst > 2.0 * err.max(), (err, raw)
