"""The camera noise model (Section 4.2.1, Eqs. 16–17) and 8-bit quantization.

For a clean image S (grey levels, float) the sensor gives

    I = S + N(μ, σ²) + D + N(0, D) + N(0, σ_r²),   D = dark_current · t_int

then clipping to [0, 255] and rounding to 8 bits. N(μ, σ²) is the paper's additive
Gaussian noise (μ = 20, σ² = 400); D is the dark signal, growing linearly with the
integration time, with its shot noise (Poisson, variance = mean in DN, taken Gaussian);
σ_r is the read-out noise. The paper's case has D = σ_r = 0. The three Gaussian terms are
independent, so they are drawn as one Gaussian of the summed variance.

Two generators (``noise.generator``), each giving every frame of every camera its own
noise, so that any frame can be regenerated alone and the images do not depend on the
number of rendering processes:

- ``counter`` (the default): counter-based. Pixel (row, col) of frame k of camera c takes
  its normal from Philox4x32-10 (Salmon et al., SC 2011) at counter (col, row, k, c) with
  the scenario seed as key, by Box-Muller: any pixel, and so any region of interest, is the
  same bit for bit whatever else is drawn. The renderer computes it in its last shader pass
  (``render.shaders``); ``counter_noise`` here is its numpy twin and reference.
- ``numpy``: numpy's PCG64 stream per frame and camera, ``frame_rng`` (the images of
  capturekit before the counter-based generator, and the calibration and benchmark draws
  that name their own stream).
"""

from __future__ import annotations

import numpy as np

from capturekit.core.config.scenario import NoiseConfig
from capturekit.errors import ScenarioError

_M0, _M1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
_W0, _W1 = np.uint32(0x9E3779B9), np.uint32(0xBB67AE85)
_LOW = np.uint64(0xFFFFFFFF)


def frame_rng(seed: int, frame_index: int, camera_index: int) -> np.random.Generator:
    """The random stream of one frame of one camera (the ``numpy`` generator)."""
    return np.random.default_rng(np.random.SeedSequence([seed, frame_index, camera_index]))


def noise_moments(config: NoiseConfig) -> tuple[float, float]:
    """The mean and σ of the summed Gaussian terms, grey levels."""
    dark = config.dark_current_dn_s * config.integration_time_s
    return config.mean + dark, float(np.sqrt(config.variance + dark + config.read_noise_dn**2))


def noisy_float(clean: np.ndarray, config: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """The noisy image before clipping and quantization (float32), ``numpy`` generator."""
    mean, sigma = noise_moments(config)
    noise = rng.standard_normal(clean.shape, dtype=np.float32)
    noise *= np.float32(sigma)
    noise += np.float32(mean)
    noise += clean
    return noise


def quantize(image: np.ndarray) -> np.ndarray:
    """Clip to [0, 255] and round to uint8."""
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def add_noise(clean: np.ndarray, config: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """The camera's 8-bit image of a clean float image, ``numpy`` generator."""
    return quantize(noisy_float(clean, config, rng))


def philox_key(seed: int) -> tuple[int, int]:
    """The Philox key of a scenario seed: its low and high 32 bits (seeds below 2⁶⁴)."""
    if not 0 <= seed < 1 << 64:
        raise ScenarioError(
            f"seed: expected 0 <= seed < 2**64 for the counter generator, got {seed}"
        )
    return seed & 0xFFFFFFFF, seed >> 32


def philox4x32(counter: np.ndarray, key: tuple[int, int]) -> np.ndarray:
    """Philox4x32-10 of each column of ``counter`` (4, n) uint32 under ``key``: (4, n)
    uint32, the Random123 function (known-answer tests in tests/render/test_noise.py)."""
    x0, x1, x2, x3 = (np.asarray(c, np.uint32) for c in counter)
    k0, k1 = np.uint32(key[0]), np.uint32(key[1])
    with np.errstate(over="ignore"):
        for _ in range(10):
            p0 = _M0 * x0.astype(np.uint64)
            p1 = _M1 * x2.astype(np.uint64)
            hi0, lo0 = (p0 >> np.uint64(32)).astype(np.uint32), (p0 & _LOW).astype(np.uint32)
            hi1, lo1 = (p1 >> np.uint64(32)).astype(np.uint32), (p1 & _LOW).astype(np.uint32)
            x0, x1, x2, x3 = hi1 ^ x1 ^ k0, lo1, hi0 ^ x3 ^ k1, lo0
            k0, k1 = k0 + _W0, k1 + _W1
    return np.stack([x0, x1, x2, x3])


def counter_normal(
    seed: int, frame_index: int, camera_index: int, rows: np.ndarray, cols: np.ndarray
) -> np.ndarray:
    """Standard normals (float32) of the pixels (rows, cols) of one frame of one camera,
    ``counter`` generator: the Philox words at counter (col // 4, row, frame, camera) under
    the seed's key make two Box-Muller pairs on their top 24 bits (u1 in (0, 1], so the log
    is finite), r·cos and r·sin of each: columns 4k, 4k + 1 from words 0, 1 and columns
    4k + 2, 4k + 3 from words 2, 3."""
    for name, value in (("frame", frame_index), ("camera", camera_index)):
        if not 0 <= value < 1 << 32:
            raise ScenarioError(f"noise: the {name} index {value} is outside 0 ... 2**32 - 1")
    r, c = np.broadcast_arrays(np.asarray(rows, np.uint32), np.asarray(cols, np.uint32))
    r, c = r.ravel(), c.ravel()
    ctr = np.stack(
        [
            c >> np.uint32(2),
            r,
            np.full(r.size, frame_index, np.uint32),
            np.full(r.size, camera_index, np.uint32),
        ]
    )
    words = philox4x32(ctr, philox_key(seed))
    u = (words >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / 16777216.0)
    pair = (c & np.uint32(2)) != 0  # words 2, 3 for columns 4k + 2, 4k + 3
    u1 = np.where(pair, u[2], u[0]) + np.float32(0.5 / 16777216.0)
    angle = np.float32(6.2831855) * np.where(pair, u[3], u[1])
    radius = np.sqrt(np.float32(-2.0) * np.log(u1))
    odd = (c & np.uint32(1)) != 0
    z = radius * np.where(odd, np.sin(angle), np.cos(angle))
    return z.astype(np.float32).reshape(np.shape(np.broadcast_arrays(rows, cols)[0]))


def counter_noise(
    clean: np.ndarray,
    config: NoiseConfig,
    seed: int,
    frame_index: int,
    camera_index: int,
    origin: tuple[int, int] = (0, 0),
) -> np.ndarray:
    """The camera's 8-bit image of a clean float image (or of the region of interest whose
    top-left pixel is ``origin`` = (row, col) of the full image), ``counter`` generator."""
    mean, sigma = noise_moments(config)
    h, w = clean.shape
    rows, cols = np.mgrid[origin[0] : origin[0] + h, origin[1] : origin[1] + w]
    noise = counter_normal(seed, frame_index, camera_index, rows, cols)
    noise *= np.float32(sigma)
    noise += np.float32(mean)
    noise += clean
    return quantize(noise)
