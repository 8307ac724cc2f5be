"""Undistortion of the camera images before the algorithms (docs/vision.md).

The algorithms assume ideal pinhole images, which the calibrated C_L, C_R describe. When
the calibration has lens distortion, each image is resampled through it first: the maps
(for each pixel of the undistorted image, where it lies in the distorted one) are computed
once with ``cv2.initUndistortRectifyMap`` and each image is ``cv2.remap``-ed, bilinearly.
With zero distortion the images are passed through untouched. ``measure`` and
``bench vision`` both go through :class:`Undistorter`.
"""

from __future__ import annotations

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration


class Undistorter:
    """Undistorts the base pair's images with the calibrated K and distortion."""

    def __init__(self, calibration: StereoCalibration, width_px: int, height_px: int):
        self.active = calibration.distorted
        self._maps: list[tuple[np.ndarray, np.ndarray]] = []
        if not self.active:
            return
        import cv2

        for K, dist in (
            (calibration.K_left, calibration.dist_left),
            (calibration.K_right, calibration.dist_right),
        ):
            K = np.asarray(K, float)
            self._maps.append(
                cv2.initUndistortRectifyMap(
                    K, np.asarray(dist, float), None, K, (width_px, height_px), cv2.CV_32FC1
                )
            )

    def pair(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The undistorted (left, right) images, of the input dtype; the inputs themselves
        when there is no distortion."""
        if not self.active:
            return left, right
        import cv2

        out = tuple(
            np.asarray(cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT))
            for img, (mx, my) in zip((left, right), self._maps, strict=True)
        )
        return out[0], out[1]
