"""The closed loop's image-free measurement models: latency, outages, recorded errors."""

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.spatial.frames import quat_wxyz_from_rotation, transform
from capturekit.io.scenario_file import load_scenario
from capturekit.sim.sensors import (
    RecordedError,
    RecordedSource,
    TruthSource,
    apply_error,
    recorded_errors,
)

_ARGS = (np.eye(4), np.eye(4), transform(np.eye(3), [0.0, 0.1, 0.0]))


def _q(rotvec, xyz, n=12):
    q = np.zeros(n)
    q[:3], q[3:6] = rotvec, xyz
    return q


def _columns(prefix, Ts):
    cols = {}
    for c, i in zip("xyz", range(3), strict=True):
        cols[f"{prefix}_position_{c}"] = np.array([T[i, 3] for T in Ts])
    quats = [quat_wxyz_from_rotation(Rotation.from_matrix(T[:3, :3])) for T in Ts]
    for j, c in enumerate("wxyz"):
        cols[f"{prefix}_quat_{c}"] = np.array([q[j] for q in quats])
    return cols


def test_truth_arrives_after_the_latency_and_not_in_an_outage():
    sc = load_scenario(None, ["vision.latency_s=0.3", "vision.outages=[{start_s=0.5, end_s=0.75}]"])
    src = TruthSource(sc, *_ARGS)
    for k in range(4):
        src.sample(0.25 * k, _q([0, 0, 0.1 * k], [0, 0, 0]), _q([0, 0, 0], [4.0, 0, 0], 6))
    assert src.arrivals(0.29) == []
    first = src.arrivals(0.30)
    assert [a.frame for a in first] == [0] and first[0].status == "ok"
    np.testing.assert_allclose(first[0].T_r1_from_r2[:3, 3], [4.0, 0, 0], atol=1e-12)
    later = src.arrivals(10.0)
    assert [(a.frame, a.status) for a in later] == [(1, "ok"), (2, "out_of_view"), (3, "ok")]
    # The chaser turned 0.1 rad about z per frame: the target's direction turns back.
    R = later[-1].T_r1_from_r2[:3, :3]
    np.testing.assert_allclose(Rotation.from_matrix(R).as_rotvec(), [0, 0, -0.3], atol=1e-12)


def test_no_image_is_taken_once_the_gnc_stops_imaging_and_those_taken_still_arrive():
    """At the grasp the GNC needs no more images (``stop_imaging``): later samples take
    nothing (no frame, no truth, no job), the frames taken before arrive after their
    latency as before."""
    sc = load_scenario(None, ["vision.latency_s=0.5"])
    src = TruthSource(sc, *_ARGS)
    for k in range(3):
        src.sample(0.25 * k, _q([0, 0, 0], [0, 0, 0]), _q([0, 0, 0], [4.0, 0, 0], 6))
    src.stop_imaging(0.5)
    src.stop_imaging(0.75)  # the first stop counts
    for k in range(3, 8):
        src.sample(0.25 * k, _q([0, 0, 0], [0, 0, 0]), _q([0, 0, 0], [4.0, 0, 0], 6))
    assert src.stopped_s == 0.5
    assert [f for f, *_ in src.truth] == [0, 1, 2]
    assert [(a.frame, a.status) for a in src.arrivals(10.0)] == [(0, "ok"), (1, "ok"), (2, "ok")]
    assert src.arrivals(20.0) == []


def test_recorded_error_on_its_own_truth_gives_the_measurement_back():
    rng = np.random.default_rng(1)
    rand = [
        transform(Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), rng.normal(size=3))
        for _ in range(4)
    ]
    true_r2, meas_r2, true_cap, meas_cap = rand
    frames = {**_columns("r1_r2", [true_r2, true_r2]), **_columns("r1_cap", [true_cap] * 2)}
    meas = {
        "frame": np.array([1, 0]),
        "status": np.array(["ok", "not_recognised"], dtype=object),
        **_columns("r1_r2", [meas_r2, np.eye(4)]),
        **_columns("r1_cap", [meas_cap, np.eye(4)]),
    }
    errors = recorded_errors(meas, frames)
    assert errors[0].status == "not_recognised" and errors[0].E_r2 is None
    np.testing.assert_allclose(apply_error(true_r2, errors[1].E_r2), meas_r2, atol=1e-12)
    np.testing.assert_allclose(apply_error(true_cap, errors[1].E_cap), meas_cap, atol=1e-12)


def test_recorded_source_keeps_statuses_and_unrecorded_frames():
    sc = load_scenario(None, ["vision.latency_s=0.0"])
    E = transform(np.eye(3), [0.01, 0.0, 0.0])
    errors = {0: RecordedError("ok", E, E)}
    errors[1] = RecordedError("degenerate")
    src = RecordedSource(sc, *_ARGS, errors=errors)
    for k in range(3):
        src.sample(0.25 * k, _q([0, 0, 0], [0, 0, 0]), _q([0, 0, 0], [4.0, 0, 0], 6))
    got = src.arrivals(1.0)
    assert [a.status for a in got] == ["ok", "degenerate", "not_recorded"]
    np.testing.assert_allclose(got[0].T_r1_from_r2[:3, 3], [4.01, 0, 0], atol=1e-12)


def test_each_vision_sample_carries_the_encoders_reading():
    """What the vision gets of the arm (its silhouette's mask): the joint angles as the
    encoders read them at the image time, to the count, not the simulator's."""
    from capturekit.sim.chaser_sensors import JointEncoders, sensor_rng

    sc = load_scenario(None, ["chaser.encoders.counts_per_revolution=4096"])
    src = TruthSource(sc, *_ARGS)
    q = _q([0, 0, 0], [0, 0, 0])
    q[6:] = [0.1, -2.5, 1.2, 0.4, -1.7, 2.3]
    src.sample(0.0, q, _q([0, 0, 0], [4.0, 0, 0], 6))
    ((s, _),) = src._pending
    assert s.encoder_angles_rad is not None
    step = 2.0 * np.pi / 4096
    np.testing.assert_allclose(s.encoder_angles_rad / step, np.round(q[6:] / step), atol=1e-9)
    assert np.all(np.abs(s.encoder_angles_rad - q[6:]) <= 0.5 * step + 1e-12)
    assert not np.allclose(s.encoder_angles_rad, q[6:], atol=1e-6)
    angles, _ = JointEncoders(sc.chaser.encoders, sensor_rng(1, "encoders")).read(q[6:], q[6:])
    np.testing.assert_array_equal(s.encoder_angles_rad, angles)  # the arm's own encoders
