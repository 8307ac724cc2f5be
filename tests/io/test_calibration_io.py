"""calibration.json round trip and its error messages."""

import json

import numpy as np
import pytest

from capturekit.core.camera.calibration import StereoCalibration, true_calibration
from capturekit.errors import ArtifactError
from capturekit.io.calibration import read_calibration, write_calibration


@pytest.fixture()
def calib(paper):
    t = true_calibration(paper)
    K = t.K_left.copy()
    K[0, 0] *= 1.001
    return StereoCalibration.from_parts(
        K, t.K_right, t.T_r1_from_left, t.T_r1_from_right, (0.05, 0.06, 0.07)
    )


def test_round_trip_with_extra(tmp_path, calib):
    path = tmp_path / "calibration.json"
    write_calibration(path, calib, {"seed": 3, "extrinsics": {"stereo": {"baseline_m": 0.36}}})
    back = read_calibration(path)
    for name in ("C_left", "C_right", "K_left", "K_right", "T_r1_from_left", "T_r1_from_right"):
        np.testing.assert_array_equal(getattr(back, name), getattr(calib, name))
    assert (back.left_rms_px, back.right_rms_px, back.stereo_rms_px) == (0.05, 0.06, 0.07)
    data = json.loads(path.read_text())
    assert data["seed"] == 3
    assert data["extrinsics"]["stereo"]["baseline_m"] == 0.36
    assert data["extrinsics"]["T_r1_from_left"] == calib.T_r1_from_left.tolist()
    assert data["C_L"][0][0] == 1.0
    assert data["intrinsics"]["left"]["fx"] == calib.K_left[0, 0]
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically, nothing left behind


def test_extra_cannot_replace_the_record(tmp_path, calib):
    with pytest.raises(ValueError, match="C_L"):
        write_calibration(tmp_path / "c.json", calib, {"C_L": [[0.0]]})
    with pytest.raises(ValueError, match="intrinsics.left.fx"):
        write_calibration(tmp_path / "c.json", calib, {"intrinsics": {"left": {"fx": 1.0}}})


def _corrupt(path, edit):
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("C_R"), "missing key C_R"),
        (lambda d: d["intrinsics"]["left"].pop("K"), "missing key intrinsics.left.K"),
        (lambda d: d.__setitem__("C_L", [[1.0, 2.0]]), "key C_L: expected a finite 3×4"),
        (lambda d: d["C_L"][1].__setitem__(2, "x"), "key C_L: expected a finite 3×4"),
        (lambda d: d["C_L"][0].__setitem__(0, 2.0), r"key C_L: expected C\[0\]\[0\] = 1"),
        (lambda d: d["reprojection"].__setitem__("left_rms_px", None), "left_rms_px"),
        (lambda d: d.__setitem__("extrinsics", []), "missing key extrinsics.T_r1_from_left"),
    ],
)
def test_malformed_file_names_file_and_key(tmp_path, calib, edit, message):
    path = tmp_path / "calibration.json"
    write_calibration(path, calib, {})
    _corrupt(path, edit)
    with pytest.raises(ArtifactError, match=message) as err:
        read_calibration(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_missing_or_unparsable_file(tmp_path):
    with pytest.raises(ArtifactError, match="calibration not found"):
        read_calibration(tmp_path / "calibration.json")
    bad = tmp_path / "calibration.json"
    bad.write_text('{"C_L": [[1, 0')
    with pytest.raises(ArtifactError, match="malformed JSON") as err:
        read_calibration(bad)
    assert str(bad) in str(err.value)
    bad.write_text("[1, 2]")
    with pytest.raises(ArtifactError, match="expected a JSON object"):
        read_calibration(bad)


def test_distortion_round_trip_and_older_files_read_as_zeros(tmp_path, calib):
    path = tmp_path / "calibration.json"
    write_calibration(path, calib, {})
    data = json.loads(path.read_text())
    assert data["intrinsics"]["left"]["dist"] == [0.0] * 5
    assert not read_calibration(path).distorted
    t = calib
    d = StereoCalibration.from_parts(
        t.K_left,
        t.K_right,
        t.T_r1_from_left,
        t.T_r1_from_right,
        dist_left=(-0.08, 0.02, 0.001, -0.0005, 0.0),
        dist_right=(-0.07, 0.01, 0.0, 0.0, 0.0),
    )
    write_calibration(path, d, {})
    back = read_calibration(path)
    np.testing.assert_array_equal(back.dist_left, d.dist_left)
    np.testing.assert_array_equal(back.dist_right, d.dist_right)
    assert back.distorted
    for side in ("left", "right"):
        del data["intrinsics"][side]["dist"]
    path.write_text(json.dumps(data))
    old = read_calibration(path)
    np.testing.assert_array_equal(old.dist_left, np.zeros(5))
    assert not old.distorted
    data["intrinsics"]["left"]["dist"] = [0.1, 0.2]
    path.write_text(json.dumps(data))
    with pytest.raises(ArtifactError, match="intrinsics.left.dist"):
        read_calibration(path)
