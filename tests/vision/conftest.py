from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.noise import add_noise, frame_rng, quantize
from capturekit.core.config.scenario import Antialiasing
from capturekit.core.mission.scene import initial_state
from capturekit.core.spatial.frames import pose_of_transform, transform
from capturekit.io.scenario_file import load_scenario

pytest.importorskip("moderngl")
pytest.importorskip("cv2")


@pytest.fixture(scope="session")
def scene():
    """The paper's initial state, its clean stereo pair and the algorithms' context."""
    from capturekit.render.renderer import Renderer
    from capturekit.vision.context import vision_context

    sc = load_scenario()
    state = initial_state(sc)
    # The images these tests' thresholds were set on: 4× MSAA (the previous renderer, bit
    # for bit). Their edge-of-noise tests hold for these seeds, not for every seed (over
    # 200 seeds at σ = 28 one pose of 74 exceeds 1.5°; the paper's algorithm exceeds 6° in
    # 5 of 40 at σ = 20); on the analytic anti-aliasing's images the same statistics are
    # 3 of 68 and 7 of 40, the medians equal (docs/rendering.md).
    renderer = Renderer(replace(sc, render=replace(sc.render, antialiasing=Antialiasing.MSAA)))
    clean = {cam: renderer.render_state(state, cam) for cam in ("base_left", "base_right")}
    T_t = state.bodies["target"]
    # "ctx": the paper's operator click (the tests of its steps); "ctx_auto": the default.
    ctx = vision_context(operator_scenario(sc), true_calibration(sc), state)
    ctx_auto = vision_context(sc, true_calibration(sc), state)
    return {
        "scenario": sc,
        "state": state,
        "renderer": renderer,
        "clean": clean,
        "ctx": ctx,
        "ctx_auto": ctx_auto,
        "T_target": T_t,
    }


def operator_scenario(sc):
    from dataclasses import replace

    from capturekit.core.config.sensing import Acquisition

    return replace(sc, vision=replace(sc.vision, acquisition=Acquisition.OPERATOR))


def noisy_pair(scene, seed):
    sc = scene["scenario"]
    return [
        add_noise(scene["clean"][cam], sc.noise, frame_rng(seed, 0, i))
        for i, cam in enumerate(("base_left", "base_right"))
    ]


def clean_pair(scene):
    return [quantize(scene["clean"][cam]) for cam in ("base_left", "base_right")]


def truth_r1_r2(scene):
    from capturekit.core.spatial.frames import invert_transform
    from capturekit.core.spatial.geometry import target_support_frames

    state, sc = scene["state"], scene["scenario"]
    T_o2_from_r1 = state.bodies["base"] @ transform(np.eye(3), sc.chaser.base.r1_offset)
    return (
        invert_transform(T_o2_from_r1)
        @ scene["T_target"]
        @ target_support_frames(sc.target).T_points_from_r2
    )


def pose_error(T_meas, T_true):
    p, psi = pose_of_transform(T_meas)
    p0, psi0 = pose_of_transform(T_true)
    return p - p0, psi - psi0


def context_for(scene, key, name):
    """The scene's context ``key`` for algorithm ``name``: for ``paper`` with the precision
    gate open (its Hough corners give poses of 1σ 1–2 cm and 1–5° at these ranges, which
    the gate refuses: tests/vision/test_algorithms.py), so that its steps can be tested."""
    from dataclasses import replace

    ctx = scene[key]
    if name != "paper":
        return ctx
    return replace(
        ctx, verify=replace(ctx.verify, max_position_std_m=1.0, max_attitude_std_deg=90.0)
    )
