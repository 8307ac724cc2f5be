"""The OpenCV fitting half of the calibration, on exact marker images (no rendering)."""

import numpy as np
import pytest

from capturekit.core.camera.calibration import board_poses, marker_points_board, true_calibration
from capturekit.core.camera.pinhole import project
from capturekit.errors import CaptureKitError
from capturekit.io.scenario_file import load_scenario

pytest.importorskip("cv2")


def _exact_pixels(sc, poses):
    truth = true_calibration(sc)
    pts = marker_points_board(sc.calibration)
    pixels = ([], [])
    for T in poses:
        P = pts @ T[:3, :3].T + T[:3, 3]
        pixels[0].append(project(truth.C_left, P))
        pixels[1].append(project(truth.C_right, P))
    return truth, pts, pixels


def test_exact_marker_centres_give_the_true_calibration():
    from capturekit.vision.calibration import calibration_errors, fit_stereo

    sc = load_scenario(None, ["calibration.views=8"])
    poses = board_poses(sc, np.random.default_rng(3))
    truth, pts, pixels = _exact_pixels(sc, poses)
    size = (sc.cameras.width_px, sc.cameras.height_px)
    # A vanishing marker radius: no ellipse-centre correction on the exact centres.
    fit = fit_stereo(pixels, poses, pts, 1e-9, size, distorted=False)
    np.testing.assert_allclose(fit.calibration.K_left, truth.K_left, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(fit.calibration.C_right, truth.C_right, rtol=0, atol=1e-6)
    assert max(fit.planar_rms_px) < 1e-3 and fit.calibration.stereo_rms_px < 1e-3
    errors = calibration_errors(sc, fit.calibration, fit.R_right_from_left, fit.T_right_from_left_m)
    assert errors["check_points"]["triangulation_error_m"]["max"] < 1e-5
    assert errors["stereo_vs_fixture"]["translation_m"] < 1e-5


def test_markers_off_the_fixture_are_refused():
    from capturekit.vision.calibration import fit_stereo

    sc = load_scenario(None, ["calibration.views=8"])
    poses = board_poses(sc, np.random.default_rng(3))
    _, pts, pixels = _exact_pixels(sc, poses)
    size = (sc.cameras.width_px, sc.cameras.height_px)
    shifted = [T.copy() for T in poses]
    for k, T in enumerate(shifted):
        # The fixture's poses 5 cm off the imaged ones, a different way in each view.
        T[:3, 3] += [0.0, 0.05 * (-1) ** k, 0.05 * (k % 3 - 1)]
    with pytest.raises(CaptureKitError, match="do not fit the fixture's board poses"):
        fit_stereo(pixels, shifted, pts, 1e-9, size, distorted=False)
