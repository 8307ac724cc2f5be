"""The paper's chain step by step on a drawn support: each result kept, a failure kept as
its reason."""

import cv2
import numpy as np

from capturekit.vision.step_trace import trace_steps
from capturekit.vision.steps import LINE_NAMES, corner_points

HOUGH = (0.5, 0.25)
# A triangular frame 6–26 px wide: P1, P3, P5 its outer corners, P2, P4, P6 its inner ones.
OUTER = np.array([[150, 40], [150, 160], [40, 100]])
INNER = np.array([[144, 55], [144, 145], [66, 100]])


def _image():
    img = np.full((200, 200), 20, np.uint8)
    cv2.fillPoly(img, [OUTER.astype(np.int32)], 200)
    cv2.fillPoly(img, [INNER.astype(np.int32)], 20)
    return img


def test_the_support_and_its_corners():
    img = _image()
    t = trace_steps(img, np.array([115.0, 100.0]), np.array([175.0, 100.0]), HOUGH)
    assert t.recognised and t.detail == ""
    assert t.noisy is img and t.filtered.shape == img.shape
    assert set(np.unique(t.edges)) == {0, 255}
    assert len(t.lines) >= 6 and t.hough_bins == HOUGH
    assert tuple(t.support) == LINE_NAMES  # the order the pictures colour them in
    np.testing.assert_array_equal(t.corners_uv, corner_points(dict(t.support)))
    expected = np.array([OUTER[0], INNER[0], OUTER[1], INNER[1], OUTER[2], INNER[2]], float)
    np.testing.assert_allclose(t.corners_uv, expected, atol=1.5)


def test_reference_points_in_empty_sky_are_a_kept_reason():
    t = trace_steps(_image(), np.array([10.0, 10.0]), np.array([20.0, 15.0]), HOUGH)
    assert not t.recognised and t.corners_uv is None
    assert t.detail == "no line separates the reference points"
    assert len(t.lines) >= 6  # the steps before recognition are kept
