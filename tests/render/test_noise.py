"""The camera noise (docs/rendering.md, noise): the counter-based generator's Philox known
answers, the shader's noise equal to its numpy twin bit for bit, any region equal to the
full frame's, the statistics per frame, camera and seed, and the same distribution as the
numpy generator's."""

from dataclasses import replace

import numpy as np
import pytest

from capturekit.core.camera.noise import (
    add_noise,
    counter_noise,
    counter_normal,
    frame_rng,
    philox4x32,
)
from capturekit.core.config.scenario import NoiseGenerator
from capturekit.core.mission.scene import initial_state
from capturekit.errors import ScenarioError
from capturekit.io.scenario_file import load_scenario

# Random123's known-answer vectors for philox4x32-10 (kat_vectors): counter, key, output.
KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    (
        (0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344),
        (0xA4093822, 0x299F31D0),
        (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1),
    ),
]
N = 512 * 512


def test_philox_known_answers():
    for ctr, key, expected in KAT:
        got = philox4x32(np.array(ctr, np.uint32)[:, None], key)[:, 0]
        assert [int(v) for v in got] == list(expected)


def test_counter_streams_are_checked():
    with pytest.raises(ScenarioError, match="frame index"):
        counter_normal(0, 1 << 32, 0, np.zeros(1), np.zeros(1))
    with pytest.raises(ScenarioError, match="seed"):
        counter_normal(1 << 64, 0, 0, np.zeros(1), np.zeros(1))


def test_counter_normals_are_standard_normal():
    from scipy import stats

    rows, cols = np.mgrid[0:512, 0:512]
    z = counter_normal(2010, 3, 1, rows, cols).ravel().astype(np.float64)
    assert abs(z.mean()) < 4 / np.sqrt(N) and abs(z.std() - 1) < 4 / np.sqrt(2 * N)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # The tails: Box-Muller on 24-bit uniforms reaches 5.9 σ.
    assert abs((np.abs(z) > 3).mean() - 2 * stats.norm.sf(3)) < 4e-4
    assert np.abs(z).max() < 6.0


moderngl = pytest.importorskip("moderngl")

from capturekit.render.renderer import Renderer  # noqa: E402
from capturekit.render.worker import init_worker, noisy_image  # noqa: E402


@pytest.fixture(scope="module")
def renderer(paper_renderer):
    return paper_renderer


@pytest.mark.parametrize("cam_index,camera", [(0, "base_left"), (1, "base_right")])
def test_the_shader_draws_its_numpy_twin_bit_for_bit(scenario, renderer, cam_index, camera):
    state = initial_state(scenario)
    clean = renderer.render_state(state, camera)
    for seed, frame in ((scenario.seed, 0), (scenario.seed, 7), ((1 << 40) + 5, 1 << 30)):
        got = renderer.render_state_noisy(state, camera, scenario.noise, (seed, frame, cam_index))
        want = counter_noise(clean, scenario.noise, seed, frame, cam_index)
        np.testing.assert_array_equal(got, want)


def test_any_region_equals_the_full_frame(scenario, renderer):
    state = initial_state(scenario)
    clean = renderer.render_state(state, "base_left")
    full = renderer.render_state_noisy(state, "base_left", scenario.noise, (scenario.seed, 5, 0))
    for r0, c0, h, w in ((0, 0, 16, 16), (101, 37, 50, 83), (300, 355, 90, 130), (500, 509, 12, 3)):
        roi = counter_noise(
            clean[r0 : r0 + h, c0 : c0 + w], scenario.noise, scenario.seed, 5, 0, origin=(r0, c0)
        )
        np.testing.assert_array_equal(roi, full[r0 : r0 + h, c0 : c0 + w])


def _flat(renderer, noise, stream):
    """The shader's noisy image of an empty view (clean image 0), as float."""
    return renderer.render_noisy(np.eye(4), [], noise, stream).astype(np.float64)


@pytest.fixture(scope="module")
def flat_renderer():
    r = Renderer(load_scenario(None, ["render.stars=0"]))  # an empty view is all black
    yield r
    r.release()


@pytest.fixture(scope="module")
def flat_images(flat_renderer):
    # No clipping (mean 100): the quantized noise itself.
    sc = flat_renderer.scenario
    noise = replace(sc.noise, mean=100.0, variance=400.0)
    return {
        (seed, frame, cam): _flat(flat_renderer, noise, (seed, frame, cam))
        for seed in (sc.seed, sc.seed + 1)
        for frame in (0, 1, 2)
        for cam in (0, 1)
    }


def test_mean_and_sigma_per_frame_and_camera(flat_images):
    sigma = np.sqrt(400.0 + 1.0 / 12.0)  # with the quantization's uniform error
    for img in flat_images.values():
        assert abs(img.mean() - 100.0) < 4 * sigma / np.sqrt(N)
        assert abs(img.std() - sigma) < 4 * sigma / np.sqrt(2 * N)


def test_frames_cameras_and_seeds_are_independent(flat_images):
    bound = 4 / np.sqrt(N)
    keys = list(flat_images)
    for i, a in enumerate(keys):
        for b in keys[i + 1 :]:
            r = np.corrcoef(flat_images[a].ravel(), flat_images[b].ravel())[0, 1]
            assert abs(r) < bound, (a, b, r)


def test_neighbouring_pixels_are_independent(flat_images):
    img = flat_images[next(iter(flat_images))] - 100.0
    # Columns 4k..4k+3 share one Philox call: every column phase, the squares too (the two
    # normals of a Box-Muller pair share its radius), and vertical neighbours.
    for j in range(4):
        a, b = img[:, j:-1:4], img[:, j + 1 :: 4][:, : img[:, j:-1:4].shape[1]]
        bound = 4 / np.sqrt(a.size)
        assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < bound, j
        assert abs(np.corrcoef((a**2).ravel(), (b**2).ravel())[0, 1]) < bound, j
    assert abs(np.corrcoef(img[:-1].ravel(), img[1:].ravel())[0, 1]) < 4 / np.sqrt(N)


def test_the_same_distribution_as_the_numpy_generator(flat_renderer):
    """The paper's noise on black space (clipped at 0): the counter generator's levels and
    the numpy generator's are one distribution (two-sample chi-square on the histograms)."""
    from scipy import stats

    sc = flat_renderer.scenario
    counter = _flat(flat_renderer, sc.noise, (sc.seed, 11, 0))
    black = np.zeros((512, 512), np.float32)
    numpy_gen = add_noise(black, sc.noise, frame_rng(sc.seed, 11, 0))
    edges = np.r_[-0.5, np.arange(5.5, 90.5, 5.0), 255.5]
    h1, _ = np.histogram(counter, edges)
    h2, _ = np.histogram(numpy_gen, edges)
    assert stats.chi2_contingency(np.vstack([h1, h2]))[1] > 1e-3
    assert abs(counter.mean() - numpy_gen.mean()) < 0.2


def test_the_numpy_generator_is_the_previous_images(scenario):
    """noise.generator = "numpy" gives the images of capturekit before the counter generator:
    the clean image plus numpy's PCG64 stream of (seed, frame, camera)."""
    sc = replace(scenario, noise=replace(scenario.noise, generator=NoiseGenerator.NUMPY))
    r = init_worker(sc)
    state = initial_state(sc)
    got = noisy_image(r, sc, state, 3, 1)
    want = add_noise(r.render_state(state, "base_right"), sc.noise, frame_rng(sc.seed, 3, 1))
    np.testing.assert_array_equal(got, want)


def test_a_distorted_camera_gets_the_noise_after_its_lens():
    """With lens distortion the image is resampled on the CPU, uploaded and given the same
    per-pixel noise: still the numpy twin's, bit for bit."""
    sc = load_scenario(None, ["cameras.distortion=[-0.08, 0.02, 0.001, -0.0005, 0.0]"])
    r = Renderer(sc)
    state = initial_state(sc)
    clean = r.render_state(state, "base_left")
    got = r.render_state_noisy(state, "base_left", sc.noise, (sc.seed, 2, 0))
    r.release()
    np.testing.assert_array_equal(got, counter_noise(clean, sc.noise, sc.seed, 2, 0))
