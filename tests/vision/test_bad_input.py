"""Bad input: blank, saturated, dark and unrecognisable frames give a status and no pose,
for every registered algorithm, and the navigation filter coasts through them."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.camera.noise import add_noise, frame_rng
from capturekit.core.gnc.navigation import PoseMeasurement, RelativeNavigationFilter
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.vision.algorithms import available, get_algorithm
from tests.vision.conftest import context_for, noisy_pair, truth_r1_r2

VISION_DT, GNC_DT, LATENCY = 0.25, 0.1, 0.5


def _bad_pairs(scene):
    """One pair of each kind of bad frame."""
    sc = scene["scenario"]
    shape = scene["clean"]["base_left"].shape
    rng = np.random.default_rng(5)
    blank = np.zeros(shape, np.uint8)
    white = np.full(shape, 255, np.uint8)
    noise = add_noise(np.zeros(shape, np.float32), sc.noise, frame_rng(9, 0, 0))
    dark = [
        add_noise(0.02 * scene["clean"][cam], sc.noise, frame_rng(11, 0, i))
        for i, cam in enumerate(("base_left", "base_right"))
    ]
    scrambled = [rng.permutation(img.ravel()).reshape(shape) for img in noisy_pair(scene, 3)]
    return {
        "blank": (blank, blank),
        "saturated": (white, white),
        "noise": (noise, noise),
        "dark": tuple(dark),
        "scrambled": tuple(scrambled),
        "blank left": (blank, noisy_pair(scene, 4)[1]),
    }


@pytest.mark.parametrize("acquisition", ["ctx", "ctx_auto"])
@pytest.mark.parametrize("name", available())
def test_bad_frames_have_a_status_and_no_pose(scene, name, acquisition):
    alg = get_algorithm(name)(context_for(scene, acquisition, name))
    assert alg.measure(*noisy_pair(scene, 1)).ok  # tracking, when the algorithm tracks
    for kind, (left, right) in _bad_pairs(scene).items():
        m = alg.measure(left, right)
        assert not m.ok, kind
        assert m.status.value in {"not_recognised", "out_of_view", "degenerate"}, kind
        assert np.isnan(m.T_r1_from_r2).all() and np.isnan(m.T_r1_from_cap).all(), kind
    # … and it finds the support again afterwards, without a new operator click.
    assert alg.measure(*noisy_pair(scene, 2)).ok


@pytest.mark.parametrize("acquisition", ["ctx", "ctx_auto"])
@pytest.mark.parametrize("name", available())
def test_the_navigation_coasts_through_bad_frames(scene, name, acquisition):
    """Good frames for 3 s, 3 s of bad ones, good again: the filter fuses only ok poses
    (as ClosedLoopGNC does), keeps its estimate and grows its uncertainty while coasting,
    and fuses again after."""
    sc = scene["scenario"]
    T_true = truth_r1_r2(scene)
    f = RelativeNavigationFilter(
        sc.navigation,
        ArmGeometry.from_config(sc.chaser).T_base_from_r1,
        target_support_frames(sc.target).T_points_from_r2,
        LATENCY,
        GNC_DT,
    )
    alg = get_algorithm(name)(context_for(scene, acquisition, name))
    bad = list(_bad_pairs(scene).values())
    queue: list[tuple[float, np.ndarray | None]] = []
    fused: list[tuple[float, bool]] = []
    std, err = {}, {}
    n_img = 0
    for k in range(round(9.0 / GNC_DT) + 1):
        t = k * GNC_DT
        while n_img * VISION_DT <= t + 1e-9:
            t_img = n_img * VISION_DT
            pair = bad[n_img % len(bad)] if 3.0 <= t_img < 6.0 else noisy_pair(scene, 100 + n_img)
            m = alg.measure(*pair)
            queue.append((t_img, m.T_r1_from_r2 if m.ok else None))
            n_img += 1
        f.advance(t, np.zeros(3), np.zeros(3))
        while queue and queue[0][0] + LATENCY <= t + 1e-9:
            t_img, T = queue.pop(0)
            if T is not None:
                res = f.fuse(PoseMeasurement(t_img, T), t, np.zeros(3), np.zeros(3))
                fused.append((t_img, res.accepted))
        if f.initialised and round(t * 10) in (35, 85, 65):
            T_est = f.T_r1_from_r2()
            std[round(t * 10)] = np.sqrt(np.diag(f.pose_covariance()))
            err[round(t * 10)] = np.r_[
                np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]),
                Rotation.from_matrix(T_true[:3, :3].T @ T_est[:3, :3]).magnitude(),
            ]
    assert not any(3.0 <= t_img < 6.0 for t_img, _ in fused)  # no pose from a bad frame
    assert any(t_img >= 6.0 and ok for t_img, ok in fused)  # fused again after
    # Coasting (at 6.5 s, the last fusion from an image before 3 s): the uncertainty grew,
    # the estimate stayed within it; after the return the error shrinks again.
    assert np.all(std[65] > std[35])
    assert err[65][0] < 0.15
    if name == "subpixel":  # the paper's method is biased beyond the filter's σ (bench)
        assert err[65][0] < 3.0 * np.linalg.norm(std[65][:3])
    assert err[85][0] < err[65][0] or err[85][0] < 0.01
