"""The camera noise model (Section 4.2.1, Eqs. 16–17) and 8-bit quantization.

For a clean image S (grey levels, float) the sensor gives

    I = S + N(μ, σ²) + D + N(0, D) + N(0, σ_r²),   D = dark_current · t_int

then clipping to [0, 255] and rounding to 8 bits. N(μ, σ²) is the paper's additive
Gaussian noise (μ = 20, σ² = 400); D is the dark signal, growing linearly with the
integration time, with its shot noise (Poisson, variance = mean in DN, taken Gaussian);
σ_r is the read-out noise. The paper's case has D = σ_r = 0. Every frame and camera draws
from its own stream, seeded by (scenario seed, frame index, camera index), so any frame can
be regenerated alone.
"""

from __future__ import annotations

import numpy as np

from capturekit.core.config.scenario import NoiseConfig


def frame_rng(seed: int, frame_index: int, camera_index: int) -> np.random.Generator:
    """The random stream of one frame of one camera."""
    return np.random.default_rng(np.random.SeedSequence([seed, frame_index, camera_index]))


def noisy_float(clean: np.ndarray, config: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """The noisy image before clipping and quantization (float32)."""
    dark = config.dark_current_dn_s * config.integration_time_s
    sigma = float(np.sqrt(config.variance + dark + config.read_noise_dn**2))
    # The three Gaussian terms are independent, so one draw with the summed variance is
    # the same distribution and a third of the cost.
    noise = rng.standard_normal(clean.shape, dtype=np.float32)
    noise *= np.float32(sigma)
    noise += np.float32(config.mean + dark)
    noise += clean
    return noise


def quantize(image: np.ndarray) -> np.ndarray:
    """Clip to [0, 255] and round to uint8."""
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def add_noise(clean: np.ndarray, config: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """The camera's 8-bit image of a clean float image."""
    return quantize(noisy_float(clean, config, rng))
