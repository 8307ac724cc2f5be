"""Rendering worker: one renderer (one EGL context) per process, noise included.

A module of its own, importing only ``core`` and the renderer, so that a spawned worker
process starts quickly.
"""

from __future__ import annotations

import os

import numpy as np

from capturekit.core.camera.noise import add_noise, frame_rng, quantize
from capturekit.core.config.scenario import Scenario
from capturekit.core.mission.scene import SceneState

STEREO_CAMERAS = ("base_left", "base_right")

_STATE: dict[str, object] = {}

PairResult = tuple[int, list[np.ndarray], list[np.ndarray | None]]


def init_worker(scenario: Scenario, pooled: bool = False) -> None:
    """Create this process's renderer."""
    if pooled:
        # Each process runs its own llvmpipe with one raster thread; the processes share
        # the cores (a GPU driver ignores this).
        os.environ.setdefault("LP_NUM_THREADS", "1")
    from capturekit.render.renderer import Renderer

    _STATE["renderer"] = Renderer(scenario)
    _STATE["scenario"] = scenario


def render_pair(index: int, state: SceneState, keep_clean: bool) -> PairResult:
    """Frame ``index``: the noisy 8-bit stereo pair, and the clean pair if asked."""
    from capturekit.render.renderer import Renderer

    renderer = _STATE["renderer"]
    scenario = _STATE["scenario"]
    assert isinstance(renderer, Renderer) and isinstance(scenario, Scenario)
    noisy: list[np.ndarray] = []
    clean: list[np.ndarray | None] = []
    for cam_index, cam in enumerate(STEREO_CAMERAS):
        img = renderer.render_state(state, cam)
        noisy.append(add_noise(img, scenario.noise, frame_rng(scenario.seed, index, cam_index)))
        clean.append(quantize(img) if keep_clean else None)
    return index, noisy, clean
