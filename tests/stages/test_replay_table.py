"""The closed-loop table computed for all records at once is the row-by-row table bit for
bit (``reference_table``): estimate, reference, errors, NEES, measurements, thrusters and
the end-effector columns."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.conftest import short

pytest.importorskip("dartpy")


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    if a.dtype == object or b.dtype == object:
        return a.dtype == b.dtype and a.tolist() == b.tolist()
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("capture", [False, True])
def test_batched_table_is_the_row_by_row_table(capture):
    from capturekit.core.arm.capture import T_cap_from_grasp
    from capturekit.core.mission.events import Sensing
    from capturekit.stages._replay_table import closed_loop_table, wrist_rows
    from capturekit.stages.replay import ReplayConfig, _build_loop
    from tests.stages.reference_table import reference_table

    # An outage (frames without a pose) and the approach's start; with the capture on,
    # the arm's controller gives the joint commands.
    sc = short(7.0, "vision.outages=[{start_s=1.0, end_s=2.0}]")
    config = ReplayConfig(sc, Path("unused"), sensing=Sensing.TRUTH, capture=capture)
    loop = _build_loop(config, sc, sc.capture.planner)
    cols = loop.sim.run().truth.to_columns()
    step_s = 1.0 / sc.simulation.control_rate_hz
    ks = [round(r.time_s / step_s) for r in loop.gnc.records]
    args = (
        loop.gnc.records,
        cols,
        ks,
        loop.gnc.thrusters.count,
        step_s * 1e3,
        loop.sim.joint_hold.setpoint_rad.tolist(),
        T_cap_from_grasp(sc.capture),
        wrist_rows(
            loop.hooks.wrist.log() if loop.hooks is not None else None,
            np.array([r.time_s for r in loop.gnc.records]),
            step_s,
        ),
    )
    got, err, nees = closed_loop_table(*args)
    want, err_ref, nees_ref = reference_table(*args)
    assert list(got) == list(want)
    bad = [name for name in want if not _same(got[name], want[name])]
    assert bad == []
    assert _same(err, err_ref) and _same(nees, nees_ref)
    # The run has what the columns are for: no estimate at first, poses not ok in the
    # outage, an estimate and thrust later.
    assert np.isnan(got["est_r1_r2_quat_w"][0]) and np.isfinite(got["nees"]).sum() > 20
    assert (got["meas_status"] == "out_of_view").sum() == 4
    assert np.abs(got["thrust_force_x"]).max() > 0
