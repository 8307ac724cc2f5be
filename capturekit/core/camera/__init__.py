"""Camera geometry: pinhole model, stereo reconstruction, calibration, noise, viewpoints,
measurement records."""
