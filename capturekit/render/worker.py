"""Rendering worker: one renderer (one EGL context) per process, noise included.

A module of its own, importing only ``core`` and the renderer, so that a spawned worker
process starts quickly. The context, its programs and framebuffers are made once per
process and reused for every pair.
"""

from __future__ import annotations

import json
import os
from typing import TYPE_CHECKING

import numpy as np

from capturekit.core.camera.noise import add_noise, frame_rng, quantize
from capturekit.core.camera.pixel_box import PixelBox
from capturekit.core.config.scenario import NoiseGenerator, Scenario
from capturekit.core.mission.scene import SceneState

if TYPE_CHECKING:
    from capturekit.render.renderer import Renderer

STEREO_CAMERAS = ("base_left", "base_right")
_SCENE_SECTIONS = ("render", "cameras", "target", "chaser", "orbit")

_STATE: dict[str, object] = {}

PairResult = tuple[int, list[np.ndarray], list[np.ndarray | None]]


def init_worker(scenario: Scenario, pooled: bool = False) -> Renderer:
    """This process's renderer for ``scenario``: the one it has if made for the same
    scene (``_scene_key``), else a new one."""
    if pooled:
        # Each process runs its own llvmpipe with one raster thread; the processes share
        # the cores (a GPU driver ignores this).
        os.environ.setdefault("LP_NUM_THREADS", "1")
    from capturekit.render.renderer import Renderer

    key = _scene_key(scenario)
    old = _STATE.get("renderer")
    if not (isinstance(old, Renderer) and _STATE.get("key") == key):
        if isinstance(old, Renderer):
            old.release()
        _STATE["renderer"] = Renderer(scenario)
        _STATE["key"] = key
    _STATE["scenario"] = scenario
    renderer = _STATE["renderer"]
    assert isinstance(renderer, Renderer)
    return renderer


def worker_ready() -> bool:
    """A task that returns once its process has started (its initializer has run)."""
    return True


def _scene_key(scenario: Scenario) -> str:
    """What the renderer is made from: another scenario with the same scene, cameras and
    lighting (another seed, noise or mission) reuses this process's context."""
    d = scenario.to_dict()
    return json.dumps({k: d[k] for k in _SCENE_SECTIONS}, sort_keys=True)


def noisy_image(
    renderer: Renderer,
    scenario: Scenario,
    state: SceneState,
    index: int,
    cam_index: int,
    region: PixelBox | None = None,
) -> np.ndarray:
    """Camera ``cam_index``'s 8-bit image of frame ``index``, the scenario's noise
    generator's (``core.camera.noise``); ``region``: the pixels needed (``render_noisy``;
    the ``numpy`` generator draws the whole image's noise, so every pixel)."""
    cam = STEREO_CAMERAS[cam_index]
    if scenario.noise.generator is NoiseGenerator.COUNTER:
        return renderer.render_state_noisy(
            state, cam, scenario.noise, (scenario.seed, index, cam_index), region
        )
    clean = renderer.render_state(state, cam)
    return add_noise(clean, scenario.noise, frame_rng(scenario.seed, index, cam_index))


def render_pair(
    index: int,
    state: SceneState,
    keep_clean: bool,
    regions: tuple[PixelBox, PixelBox] | None = None,
) -> PairResult:
    """Frame ``index``: the noisy 8-bit stereo pair, and the clean pair if asked;
    ``regions``: the pixels of each image needed (``noisy_image``)."""
    renderer = _STATE["renderer"]
    scenario = _STATE["scenario"]
    assert isinstance(scenario, Scenario)
    from capturekit.render.renderer import Renderer

    assert isinstance(renderer, Renderer)
    noisy: list[np.ndarray] = []
    clean: list[np.ndarray | None] = []
    for cam_index, cam in enumerate(STEREO_CAMERAS):
        region = None if regions is None else regions[cam_index]
        noisy.append(noisy_image(renderer, scenario, state, index, cam_index, region))
        clean.append(quantize(renderer.render_state(state, cam)) if keep_clean else None)
    return index, noisy, clean


def render_noisy_pair(index: int, state: SceneState) -> list[np.ndarray]:
    """Frame ``index``'s noisy 8-bit stereo pair (the closed loop's request)."""
    return render_pair(index, state, False)[1]
