"""simulate → calibrate → render → pictures of the paper's steps on one frame."""

import json
import shutil

import numpy as np
import pytest

from capturekit.errors import CaptureKitError, ScenarioError
from capturekit.io.images import read_png
from capturekit.report.step_figures import LINE_COLOURS, PICTURES
from capturekit.stages.pictures import (
    StepPicturesConfig,
    SupportNotRecognisedError,
    step_pictures,
)
from tests.conftest import short

pytest.importorskip("moderngl")
pytest.importorskip("dartpy")
pytest.importorskip("cv2")
pytest.importorskip("matplotlib")


def _rgb(path):
    img = read_png(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4), path
    return img[..., 2::-1].astype(int)  # cv2 reads BGR(A)


def _colour_pixels(rgb, hex_colour, tol=40):
    target = np.array([int(hex_colour[k : k + 2], 16) for k in (1, 3, 5)])
    return int(np.all(np.abs(rgb - target) <= tol, axis=-1).sum())


def _saturated(rgb):
    return float(((rgb.max(axis=-1) - rgb.min(axis=-1)) > 80).mean())


def test_frame_0_pictures(run):
    sc, run_dir = run
    res = step_pictures(StepPicturesConfig(sc, run_dir, 0, "left"))
    assert res.recognised and res.corners_uv.shape == (6, 2)
    assert [p.name for p in res.paths] == [f"steps_{name}.png" for name in PICTURES]
    assert all(p.parent == run_dir / "figures" and p.is_file() for p in res.paths)
    by_name = {name: p for name, p in zip(PICTURES, res.paths, strict=True)}

    noisy, filtered, edges = (read_png(by_name[n]) for n in ("noisy", "filtered", "edges"))
    for img in (noisy, filtered, edges):
        assert img.shape == (sc.cameras.height_px, sc.cameras.width_px)
        assert img.dtype == np.uint8
    assert not np.array_equal(noisy, filtered)
    assert set(np.unique(edges)) == {0, 255}
    assert 0.002 < (edges > 0).mean() < 0.1

    for name in ("lines", "support", "features", "overview"):
        rgb = _rgb(by_name[name])
        assert min(rgb.shape[:2]) >= 800, name
    # The overlay is drawn: the noisy picture is grey, the support picture has each of the
    # six lines' colours.
    support = _rgb(by_name["support"])
    assert _saturated(support) > 0.002
    assert all(_colour_pixels(support, c) > 100 for c in LINE_COLOURS)
    assert _saturated(_rgb(by_name["lines"])) > 0.002

    stage = json.loads((run_dir / "manifest.json").read_text())["stages"]["pictures"]
    assert stage["status"] == "ok" and stage["frame"] == 0 and stage["side"] == "left"
    assert set(stage["artifacts"]) == {f"figures/steps_{n}.png" for n in PICTURES}


@pytest.mark.parametrize("side", ["left", "right"])
def test_frame_2_uses_the_tracked_reference_points(run, side):
    from capturekit.core.mission.scene import scene_state_from_columns
    from capturekit.io.parquet import read_table
    from capturekit.stages.measure import (
        FRAMES_SCHEMA,
        MEASUREMENTS_SCHEMA,
        MeasureConfig,
        measure,
    )
    from capturekit.vision.context import reference_points

    sc, run_dir = run
    res = step_pictures(StepPicturesConfig(sc, run_dir, 2, side))
    assert all(p.is_file() for p in res.paths)
    frames, _ = read_table(run_dir / "frames.parquet", FRAMES_SCHEMA)
    first = scene_state_from_columns(sc, frames, 0)
    pr1_first = reference_points(sc, first)[0 if side == "left" else 2]
    assert not np.allclose(res.pr1, pr1_first)  # tracked, not the first frame's
    # The pictures show exactly what the paper algorithm measures on that frame.
    measure(MeasureConfig(sc, run_dir, "paper", quiet=True))
    cols, _ = read_table(run_dir / "measurements.parquet", MEASUREMENTS_SCHEMA)
    row = int(np.flatnonzero(cols["frame"] == 2)[0])
    expected = np.array([[cols[f"{side}_p{k}_{c}"][row] for c in "uv"] for k in range(1, 7)], float)
    np.testing.assert_allclose(res.corners_uv, expected, atol=1e-9)


def test_bad_frame_or_side_is_a_clear_error(run):
    sc, run_dir = run
    for frame in (9, -1):
        with pytest.raises(ScenarioError, match=r"--frame .*out of range \(0\.\.8\)"):
            step_pictures(StepPicturesConfig(sc, run_dir, frame))
    with pytest.raises(ScenarioError, match="--side centre"):
        step_pictures(StepPicturesConfig(sc, run_dir, 0, "centre"))


def test_not_recognised_writes_the_first_steps(run, tmp_path):
    _, run_dir = run
    other = tmp_path / "run"
    shutil.copytree(run_dir, other)
    figures = other / "figures"
    figures.mkdir(exist_ok=True)
    (figures / "steps_support.png").write_bytes(b"from another frame")
    # Reference points in empty sky: no line separates them.
    sc = short(2.0, "vision.pr1_left=[40.0, 40.0]", "vision.pr2_left=[60.0, 45.0]")
    with pytest.raises(SupportNotRecognisedError, match="frame 0, left image: support not") as ei:
        step_pictures(StepPicturesConfig(sc, other, 0, "left"))
    assert isinstance(ei.value, CaptureKitError)  # one line from the CLI
    res = ei.value.result
    assert not res.recognised and res.detail
    names = ("noisy", "filtered", "edges", "lines", "overview")
    assert [p.name for p in res.paths] == [f"steps_{n}.png" for n in names]
    assert all(p.is_file() for p in res.paths)
    assert not (figures / "steps_support.png").exists()
    assert not (figures / "steps_features.png").exists()
    stage = json.loads((other / "manifest.json").read_text())["stages"]["pictures"]
    assert stage["status"] == "not_recognised" and stage["detail"] == res.detail
