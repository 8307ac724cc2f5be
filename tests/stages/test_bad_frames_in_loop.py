"""Bad input in the closed loop (issue 13): blank, dark, saturated and unrecognisable frames
give a status and no pose on the loop's own path (``stages.sensors.VisionSource``, the
``ClosedLoopGNC``), and the navigation coasts through them: its estimate stays valid, its
uncertainty grows, and it fuses again once the support is seen."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tests.conftest import short

pytest.importorskip("moderngl")
pytest.importorskip("cv2")

GOOD, BAD = (0.0, 3.0), (3.0, 6.0)  # s: the images' times of each kind
END_S = 9.0


def _bad_pairs(shape, sc):
    from capturekit.core.camera.noise import add_noise, frame_rng

    rng = np.random.default_rng(5)
    blank = np.zeros(shape, np.uint8)
    noise = add_noise(np.zeros(shape, np.float32), sc.noise, frame_rng(9, 0, 0))
    return {
        "blank": (blank, blank),
        "saturated": (np.full(shape, 255, np.uint8),) * 2,
        "noise": (noise, noise),
        "scrambled": tuple(rng.permutation(noise.ravel()).reshape(shape) for _ in range(2)),
    }


class _Scripted:
    """The GNC's measurement source: at each vision instant the ``VisionSource``'s result
    for a good pair (the paper's initial view), else for a bad one
    (a dark pair or one of ``_bad_pairs``), and one result that carries a pose with a
    status other than ok (what a plug-in algorithm might hand over)."""

    def __init__(self, sc, source, good, bad, T_wrong):
        self.sc, self.source, self.good, self.bad = sc, source, good, bad
        self.T_wrong = T_wrong
        self.pending: list = []
        self.next_frame = 0
        self.statuses: dict[float, str] = {}

    def arrivals(self, time_s):
        from dataclasses import replace

        from capturekit.sim.sensors import VisionSample

        vis = self.sc.vision
        while self.next_frame / vis.rate_hz <= time_s + 1e-9:
            k = self.next_frame
            t_img = k / vis.rate_hz
            s = VisionSample(k, t_img, np.zeros(12), np.zeros(6))
            pair = self.bad[k % len(self.bad)] if BAD[0] <= t_img < BAD[1] else self.good
            a = self.source.measure_images(s, *pair)
            if k == round(4.0 * vis.rate_hz):
                a = replace(a, status="degenerate", T_r1_from_r2=self.T_wrong)
            self.statuses[t_img] = a.status
            self.pending.append(a)
            self.next_frame += 1
        out = [a for a in self.pending if a.image_time_s + vis.latency_s <= time_s + 1e-9]
        self.pending = [a for a in self.pending if a not in out]
        return out


def test_bad_frames_give_a_status_no_pose_and_the_filter_coasts(scene_for_loop):
    """``subpixel``: the paper's method gives no pose at this range at all (its precision
    gate; tests/vision/test_bad_input.py covers its statuses)."""
    from capturekit.core.gnc.closed_loop import ClosedLoopGNC
    from capturekit.core.gnc.readings import GyroReading
    from capturekit.stages.sensors import VisionSource

    sc, cal, frames, good, dark, T_true = scene_for_loop
    source = VisionSource(sc, *frames, calibration=cal, algorithm="subpixel", workers=0)
    bad = [dark, *_bad_pairs(good[0].shape, sc).values()]
    T_wrong = T_true.copy()
    T_wrong[:3, 3] += [0.3, 0.1, -0.1]
    scripted = _Scripted(sc, source, good, bad, T_wrong)
    gnc = ClosedLoopGNC(sc, scripted, frames[0], np.linalg.inv(frames[1]), 1.0, np.eye(3))
    std, err, valid = {}, {}, []
    for k in range(round(END_S / gnc.period_s) + 1):
        t = round(k * gnc.period_s, 9)
        nav = gnc.update(GyroReading(t, np.zeros(3)))
        if t >= 1.0:
            valid.append(nav.valid)
        if round(10 * t) in (35, 65, 85):
            std[round(10 * t)] = np.sqrt(np.diag(gnc.filter.pose_covariance()))
            err[round(10 * t)] = np.linalg.norm(nav.T_r1_from_r2[:3, 3] - T_true[:3, 3])
    source.close()
    bad_times = [t for t in scripted.statuses if BAD[0] <= t < BAD[1]]
    # A status and no pose for every bad frame (and the pose of the one non-ok result is
    # not fused); the good ones are measured.
    assert all(scripted.statuses[t] != "ok" for t in bad_times)
    assert {scripted.statuses[t] for t in bad_times} <= {
        "not_recognised",
        "out_of_view",
        "degenerate",
    }
    fused = [a.image_time_s for a, _ in gnc.fusions]
    assert not any(BAD[0] <= t < BAD[1] for t in fused)
    assert any(t < BAD[0] for t in fused) and any(t >= BAD[1] for t in fused)
    # Coasting: the estimate stays valid, the uncertainty grows (6.5 s: the last fusion of
    # an image before 3 s), the estimate is not pulled by the wrong pose; after the return
    # the uncertainty shrinks.
    assert all(valid)
    assert np.linalg.norm(std[65][:3]) > 1.1 * np.linalg.norm(std[35][:3])
    assert err[65] < 0.05
    assert np.linalg.norm(std[85][:3]) < np.linalg.norm(std[65][:3])


@pytest.fixture(scope="module")
def scene_for_loop():
    """The paper's initial view: the scenario (the filter's latency and rates), the true
    calibration, the loop's frame constants, a good noisy pair, a dark one (2 % exposure)
    and the true pose of Σ_R2 in Σ_R1."""
    from capturekit.core.arm.kinematics import ArmGeometry
    from capturekit.core.camera.calibration import true_calibration
    from capturekit.core.camera.noise import add_noise, frame_rng
    from capturekit.core.mission.scene import initial_state
    from capturekit.core.spatial.frames import invert_transform, transform
    from capturekit.core.spatial.geometry import target_support_frames
    from capturekit.render.renderer import Renderer

    sc = short(END_S, f"closed_loop.duration_s={END_S}")
    state = initial_state(sc)
    renderer = Renderer(sc)
    try:
        clean = [renderer.render_state(state, cam) for cam in ("base_left", "base_right")]
    finally:
        renderer.release()
    good = tuple(add_noise(img, sc.noise, frame_rng(1, 0, i)) for i, img in enumerate(clean))
    dark = tuple(add_noise(0.02 * img, sc.noise, frame_rng(2, 0, i)) for i, img in enumerate(clean))
    T_base_from_r1 = ArmGeometry.from_config(sc.chaser).T_base_from_r1
    support = target_support_frames(sc.target)
    T_o2_from_r1 = state.bodies["base"] @ transform(np.eye(3), sc.chaser.base.r1_offset)
    T_true = invert_transform(T_o2_from_r1) @ state.bodies["target"] @ support.T_points_from_r2
    frames = (T_base_from_r1, invert_transform(support.T_points_from_r2), support.T_points_from_cap)
    return sc, true_calibration(sc), frames, good, dark, T_true


def test_bad_frames_in_the_closed_loop_table(tmp_path):
    """The loop itself: an outage renders the target away (stars only), and the table
    shows the status, no pose, nothing fused, the estimate kept and its σ growing."""
    from capturekit.core.mission.events import Sensing
    from capturekit.stages.calibrate import CalibrateConfig, calibrate
    from capturekit.stages.replay import ReplayConfig, replay

    sc = short(
        1.0,
        f"closed_loop.duration_s={END_S}",
        f"vision.outages=[{{start_s = {BAD[0]}, end_s = {BAD[1]}}}]",
        "closed_loop.render_workers=1",
    )
    run = tmp_path / "run"
    calibrate(CalibrateConfig(sc, run, quiet=True))
    r = replay(ReplayConfig(sc, run, sensing=Sensing.VISION, algorithm="subpixel", quiet=True))
    df = pd.read_parquet(r.table_path)
    bad = (df["meas_time"] >= BAD[0]) & (df["meas_time"] < BAD[1])
    assert bad.sum() == round((BAD[1] - BAD[0]) * sc.vision.rate_hz)
    assert (df["meas_status"][bad] != "ok").all() and not df["meas_accepted"][bad].any()
    assert df.loc[bad, [f"meas_r1_r2_position_{c}" for c in "xyz"]].isna().all().all()
    t = df.set_index("time")
    assert t.loc[3.0:7.0, "est_r1_r2_position_x"].notna().all()  # coasting, not lost
    sigma = np.linalg.norm(t[[f"std_position_{c}" for c in "xyz"]].to_numpy(), axis=1)
    sigma_at = dict(zip(t.index.round(1), sigma, strict=True))
    assert sigma_at[6.4] > 1.1 * sigma_at[3.4]
    assert sigma_at[8.9] < sigma_at[6.4]
    after = (df["meas_time"] >= BAD[1]) & (df["meas_status"] == "ok")
    assert after.sum() >= 6 and df["meas_accepted"][after].any()
