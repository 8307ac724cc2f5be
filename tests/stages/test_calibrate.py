"""The calibrate stage on the paper's scenario: noisy images, calibrated C_L and C_R."""

import json
import shutil

import numpy as np
import pytest

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.pinhole import project
from capturekit.core.camera.stereo import triangulate
from capturekit.errors import ArtifactError, CaptureKitError
from capturekit.io.calibration import read_calibration
from capturekit.io.manifest import read_manifest
from capturekit.io.scenario_file import load_scenario
from capturekit.stages.calibrate import CalibrateConfig, calibrate

pytest.importorskip("moderngl")
pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The default calibration (24 noisy views) of the paper's scenario, about 3 s."""
    scenario = load_scenario()
    assert scenario.calibration.noisy and scenario.calibration.views == 24
    run_dir = tmp_path_factory.mktemp("calibrate")
    return scenario, calibrate(CalibrateConfig(scenario, run_dir, quiet=True))


@pytest.fixture(scope="module")
def data(run):
    return json.loads(run[1].calibration_path.read_text())


def _rms_values(node, prefix=""):
    if isinstance(node, dict):
        for key, value in node.items():
            if "rms" in key:
                yield f"{prefix}{key}", value
            else:
                yield from _rms_values(value, f"{prefix}{key}.")


def test_artifact_keys(run, data):
    scenario, result = run
    for key in ("C_L", "C_R", "true", "intrinsics", "extrinsics", "reprojection", "errors"):
        assert key in data
    for side in ("left", "right"):
        assert set(data["intrinsics"][side]) >= {"K", "fx", "fy", "cx", "cy", "dist"}
    assert set(data["extrinsics"]) >= {"T_r1_from_left", "T_r1_from_right", "stereo", "baseline_m"}
    assert set(data["extrinsics"]["stereo"]) >= {"R_right_from_left", "T_right_from_left_m"}
    assert data["scenario_sha256"] == scenario.digest() and data["seed"] == scenario.seed
    assert data["views"]["used"] == result.views_used == scenario.calibration.views
    manifest = read_manifest(result.run_dir)
    assert "calibration.json" in manifest["stages"]["calibrate"]["artifacts"]


def test_reprojection_rms_under_a_tenth_of_a_pixel(data):
    rms = dict(_rms_values(data))
    assert {"reprojection.left_rms_px", "reprojection.stereo_rms_px"} <= set(rms)
    for key, value in rms.items():
        assert 0.0 < value < 0.1, key


@pytest.mark.parametrize("side", ["left", "right"])
def test_intrinsics_recovered(run, data, side):
    truth = true_calibration(run[0])
    K = np.asarray(data["intrinsics"][side]["K"])
    K0 = truth.K_left
    assert abs(K[0, 0] / K0[0, 0] - 1) < 1e-3  # focal length within 0.1 %
    assert abs(K[1, 1] / K0[1, 1] - 1) < 1e-3
    assert np.all(np.abs(K[:2, 2] - K0[:2, 2]) < 0.5)  # principal point within 0.5 px
    err = data["errors"][side]
    assert err["focal_rel_error"] < 1e-3
    assert max(abs(e) for e in err["principal_point_error_px"]) < 0.5
    assert err["rotation_error_deg"] < 0.05 and err["position_error_m"] < 2e-3
    assert abs(data["errors"]["baseline_error_m"]) < 1e-3


def test_round_trip_and_normalized_form(run, data):
    result = run[1]
    back = read_calibration(result.calibration_path)
    for name in ("C_left", "C_right", "K_left", "K_right", "T_r1_from_left", "T_r1_from_right"):
        np.testing.assert_allclose(getattr(back, name), getattr(result.calibration, name))
    assert back.C_left[0, 0] == 1.0 and back.C_right[0, 0] == 1.0
    truth = true_calibration(run[0])
    np.testing.assert_allclose(np.asarray(data["true"]["C_L"]), truth.C_left)
    # Calibrated, not true: close to the truth but not equal to it.
    assert not np.array_equal(back.C_left, truth.C_left)
    np.testing.assert_allclose(back.C_left, truth.C_left, rtol=0, atol=5e-3)


def test_calibrated_matrices_triangulate_at_the_rendezvous_range(run):
    """Least squares on both cameras' Eq. 6 (Eqs. 9–11) with the calibrated C_L, C_R."""
    scenario, result = run
    truth = true_calibration(scenario)
    calib = read_calibration(result.calibration_path)
    # Around R1→R2 at t = 0 (4.6 m ahead, Eq. 32) and across the common field of view.
    x, y, z = np.meshgrid([4.4, 4.6, 4.8], np.linspace(-0.5, 0.7, 5), np.linspace(-0.5, 0.7, 5))
    P = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    uv_l, uv_r = project(truth.C_left, P), project(truth.C_right, P)
    assert uv_l.min() > 0 and uv_r.max() < 511
    X = triangulate(calib.C_left, calib.C_right, uv_l, uv_r)
    err = np.linalg.norm(X - P, axis=1)
    assert err.max() < 5e-3, err.max()  # a few mm at 4.6 m
    # With the true matrices the same pixels give the points exactly.
    X0 = triangulate(truth.C_left, truth.C_right, uv_l, uv_r)
    np.testing.assert_allclose(X0, P, atol=1e-9)


def test_corrupt_calibration_is_an_artifact_error(run, tmp_path):
    path = tmp_path / "calibration.json"
    shutil.copy(run[1].calibration_path, path)
    path.write_text(path.read_text()[:-200])
    with pytest.raises(ArtifactError, match="calibration.json: malformed JSON"):
        read_calibration(path)


def test_too_few_detections_is_a_clear_error(tmp_path, monkeypatch):
    scenario = load_scenario(None, ["calibration.views=6"])
    from capturekit.vision import calibration as vcal

    monkeypatch.setattr(vcal, "detect_markers", lambda *args: None)
    with pytest.raises(CaptureKitError, match="markers found by both cameras in only 0 of 6"):
        calibrate(CalibrateConfig(scenario, tmp_path, quiet=True))
    assert not (tmp_path / "calibration.json").exists()


def test_impossible_board_poses_are_a_clear_error(tmp_path):
    scenario = load_scenario(None, ["calibration.min_distance=0.3", "calibration.max_distance=0.4"])
    with pytest.raises(CaptureKitError, match="not wholly seen by both cameras"):
        calibrate(CalibrateConfig(scenario, tmp_path, quiet=True))
