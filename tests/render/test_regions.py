"""Region rendering (docs/rendering.md, "Regions"): a box's pixels equal the whole noisy
image's bit for bit whatever the renderer drew before, the rest are 0, and a distorted
camera draws every pixel."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.camera.pixel_box import PixelBox
from capturekit.core.mission.scene import SceneState, initial_state
from capturekit.io.scenario_file import load_scenario

moderngl = pytest.importorskip("moderngl")

from capturekit.render.renderer import Renderer  # noqa: E402

W = H = 512


@pytest.fixture(scope="module")
def renderer(paper_renderer):
    return paper_renderer


def _moved(state: SceneState, offset_xyz, turn_deg) -> SceneState:
    """The scene with the target moved and turned (another frame's content)."""
    T = state.bodies["target"].copy()
    T[:3, :3] = Rotation.from_euler("xyz", turn_deg, degrees=True).as_matrix() @ T[:3, :3]
    T[:3, 3] += offset_xyz
    return replace(state, bodies={**state.bodies, "target": T})


def _noisy(renderer, scenario, state, camera, frame, box=None):
    cam_index = 0 if camera == "base_left" else 1
    return renderer.render_state_noisy(
        state, camera, scenario.noise, (scenario.seed, frame, cam_index), box
    )


@pytest.mark.parametrize("camera", ["base_left", "base_right"])
def test_a_region_equals_the_whole_image_whatever_was_drawn_before(scenario, renderer, camera):
    a = initial_state(scenario)
    b = _moved(a, [0.05, -0.03, 0.1], [3.0, -2.0, 5.0])
    rng = np.random.default_rng(7)
    boxes = [PixelBox(0, 0, W, H), PixelBox(0, 0, 1, 1), PixelBox(509, 500, W, H)]
    for _ in range(12):  # seeded random boxes, borders and odd columns included
        c0, r0 = (int(x) for x in rng.integers(0, W - 1, 2))
        c1, r1 = int(rng.integers(c0 + 1, W + 1)), int(rng.integers(r0 + 1, H + 1))
        boxes.append(PixelBox(c0, r0, c1, r1))
    for frame, (before, now) in enumerate(((a, b), (b, a))):
        whole = _noisy(renderer, scenario, now, camera, frame)
        assert whole.std() > 5  # an image with content
        for box in boxes:
            _noisy(renderer, scenario, before, camera, frame + 10)  # other pixels drawn last
            got = _noisy(renderer, scenario, now, camera, frame, box)
            drawn = box.aligned(4, W)
            assert drawn.contains(box) and drawn.col0 % 4 == 0
            np.testing.assert_array_equal(got[drawn.slices], whole[drawn.slices])
            rest = got.copy()
            rest[drawn.slices] = 0
            assert not rest.any()
        # And a whole image after a region is the whole image again.
        np.testing.assert_array_equal(_noisy(renderer, scenario, now, camera, frame), whole)


def test_an_empty_region_draws_nothing(scenario, renderer):
    got = _noisy(renderer, scenario, initial_state(scenario), "base_left", 0, PixelBox(5, 5, 5, 9))
    assert got.shape == (H, W) and not got.any()


def test_a_distorted_camera_draws_every_pixel():
    sc = load_scenario(None, ["cameras.distortion=[-0.05, 0.01, 0.0, 0.0, 0.0]"])
    r = Renderer(sc)
    try:
        state = initial_state(sc)
        whole = _noisy(r, sc, state, "base_left", 3)
        part = _noisy(r, sc, state, "base_left", 3, PixelBox(100, 100, 200, 200))
        np.testing.assert_array_equal(part, whole)
    finally:
        r.release()
