"""The report's figures, made from a synthetic closed loop with the schema's columns:
axis labels, the series drawn and their values (the Figure objects, not pixels)."""

import numpy as np
import pytest

from capturekit.io.published import read_published
from capturekit.report import figures as figs
from capturekit.report.metrics import measurement_errors, tracking_errors
from tests.report.synthetic import closed_loop_columns, events

pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def cl():
    return closed_loop_columns()


@pytest.fixture(scope="module")
def published():
    return read_published()


def lines_by_label(ax):
    return {ln.get_label(): ln for ln in ax.get_lines() if not ln.get_label().startswith("_")}


def vertical_lines_at(ax):
    return sorted(
        float(ln.get_xdata()[0])
        for ln in ax.get_lines()
        if len(set(np.atleast_1d(ln.get_xdata()))) == 1 and len(ln.get_xdata()) == 2
    )


def test_pose_tracking_draws_truth_estimate_measurement_reference(cl):
    fig = figs.pose_tracking([("run", cl)], [events()])
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes] == list(figs.POSE_LABELS)
    assert all(ax.get_xlabel() == figs.TIME_LABEL for ax in axes[3:])
    labels = lines_by_label(axes[0])
    assert {"truth", "estimate", "measurement", "reference", "desired pose reached"} <= set(labels)
    truth_x = labels["truth"].get_ydata()
    assert truth_x[0] == pytest.approx(4.6256) and truth_x[-1] == pytest.approx(1.6)
    est = labels["estimate"].get_ydata()
    assert np.isnan(est[0])  # no estimate before 0.5 s
    assert np.nanmax(np.abs(est - truth_x)) == pytest.approx(0.01, abs=1e-3)
    # ψ1 starts at the paper's 6.53° and ends at 0.
    psi1 = lines_by_label(axes[3])  # only the first axes is labelled
    assert not psi1
    y = next(ln.get_ydata() for ln in axes[3].get_lines() if ln.get_color() == "k")
    assert y[0] == pytest.approx(6.5323, abs=1e-3) and abs(y[-1]) < 1e-9
    # The measurements are drawn at their image times.
    meas_t = labels["measurement"].get_xdata()
    assert np.all(np.isfinite(meas_t)) and meas_t.min() == pytest.approx(-0.5)
    assert vertical_lines_at(axes[0]) == [12.0, 15.0, 19.0]


def test_pose_tracking_overlays_two_runs(cl):
    other = closed_loop_columns(error_scale=2.0)
    fig = figs.pose_tracking([("a", cl), ("b", other)], [events(), events("separated")])
    labels = set(lines_by_label(fig.axes[0]))
    assert {"a truth", "a estimate", "b truth", "b estimate"} <= labels
    assert "measurement" not in labels


def test_tracking_errors_with_the_papers_bounds(cl, published):
    e = tracking_errors(cl)
    fig = figs.tracking_errors([("run", e)], published, [events()])
    ax_p, ax_a = fig.axes
    assert ax_p.get_ylabel() == "position error (m)" and ax_a.get_ylabel() == "attitude error (°)"
    assert ax_a.get_xlabel() == figs.TIME_LABEL
    lp = lines_by_label(ax_p)
    assert {"x", "y", "z", "paper bound"} <= set(lp)
    assert max(np.abs(lp[c].get_ydata()).max() for c in "xyz") == pytest.approx(0.01, abs=1e-3)
    assert lp["paper bound"].get_ydata()[0] == pytest.approx(0.045)
    assert lines_by_label(ax_a)["paper bound"].get_ydata()[0] == pytest.approx(3.0)
    # The 2 m bound starts when the true distance drops below 2 m.
    near = [c for c in ax_p.collections if c.get_label() == "paper bound, < 2 m"]
    assert len(near) == 1
    seg = near[0].get_segments()[0]
    first_close = e.time_s[e.distance_m < 2.0][0]
    assert seg[0, 0] == pytest.approx(first_close) and seg[0, 1] == pytest.approx(0.02)


def test_tracking_errors_of_two_runs_are_norms(cl, published):
    a = tracking_errors(cl)
    b = tracking_errors(closed_loop_columns(error_scale=3.0))
    fig = figs.tracking_errors([("a", a), ("b", b)], published)
    lines = lines_by_label(fig.axes[0])
    assert fig.axes[0].get_ylabel() == "|position error| (m)"
    assert lines["b"].get_ydata().max() > 2.5 * lines["a"].get_ydata().max()
    assert lines["a"].get_ydata().min() >= 0.0


def test_joint_angles_in_degrees_with_commands(cl):
    fig = figs.joint_angles([("run", cl)], [events()])
    assert [ax.get_ylabel() for ax in fig.axes] == [f"θ{k} (°)" for k in range(1, 7)]
    lines = lines_by_label(fig.axes[0])
    assert {"joint angle", "command"} <= set(lines)
    theta2 = next(ln for ln in fig.axes[1].get_lines() if len(ln.get_ydata()) == len(cl["time"]))
    assert theta2.get_ydata()[0] == pytest.approx(-36.0) and theta2.get_ydata()[
        -1
    ] == pytest.approx(-16.0)


def test_joint_angles_of_the_truth_table_without_commands(cl):
    truth = {k: v for k, v in cl.items() if not k.startswith("joint_command")}
    fig = figs.joint_angles([("run", truth)], title="truth")
    assert "command" not in lines_by_label(fig.axes[0])


def test_ee_capture_pose_from_the_capture_start(cl):
    fig = figs.ee_capture_pose([("run", cl)], [events()])
    ax_p, ax_a = fig.axes
    assert "Σ_Cap" in ax_p.get_ylabel() and ax_a.get_xlabel() == figs.TIME_LABEL
    lines = lines_by_label(ax_p)
    x = lines["z"]
    assert x.get_xdata()[0] == pytest.approx(15.0)  # drawn from the capture start
    assert x.get_ydata()[0] == pytest.approx(0.5) and x.get_ydata()[-1] == pytest.approx(0.0)
    assert np.abs(lines_by_label(ax_a)["z"].get_ydata()).max() == pytest.approx(20.0)


def test_approach_with_the_desired_pose(cl):
    fig = figs.approach([("run", cl)], ((1.6, 0.0, 0.0), (0.0, 0.0, 0.0)))
    lines = lines_by_label(fig.axes[0])
    assert {"truth", "desired (Eq. 49)"} <= set(lines)
    assert lines["desired (Eq. 49)"].get_ydata()[0] == pytest.approx(1.6)
    assert [ax.get_ylabel() for ax in fig.axes] == list(figs.POSE_LABELS)


def test_measurement_errors_in_mm(cl):
    frames = {k: v for k, v in cl.items()}
    frames["frame"] = np.arange(cl["time"].size)
    meas = {k.replace("meas_", ""): v for k, v in cl.items() if k.startswith("meas_r1_r2")}
    meas |= {f"r1_cap_{k[7:]}": v for k, v in cl.items() if k.startswith("r1_cap_")}
    meas |= {
        "frame": frames["frame"],
        "time": cl["time"],
        "status": np.array(["ok"] * cl["time"].size, object),
    }
    m = measurement_errors(meas, frames, "synthetic")
    fig = figs.measurement_errors([("run", m)])
    ax = fig.axes[0]
    assert ax.get_ylabel() == "position error (mm)" and ax.get_title() == "R1→R2"
    x = lines_by_label(ax)["x"].get_ydata()
    assert np.abs(x).max() == pytest.approx(5.0, abs=0.1)  # half the 0.01 m estimate error
    assert np.abs(lines_by_label(fig.axes[1])["x"].get_ydata()).max() < 1e-9  # R1→Cap exact


def test_propellant_and_snapshots(cl):
    fig = figs.propellant([("run", cl)], [events()])
    line = lines_by_label(fig.axes[0])["run"]
    assert fig.axes[0].get_ylabel() == "propellant used (kg)"
    assert line.get_ydata()[-1] == pytest.approx(0.2)
    imgs = [np.full((30, 40), v, np.uint8) for v in (10, 20, 30)]
    fig = figs.snapshots(imgs, ["a", "b", "c"])
    assert [ax.get_title() for ax in fig.axes] == ["a", "b", "c"]
    assert [int(ax.get_images()[0].get_array().max()) for ax in fig.axes] == [10, 20, 30]
    assert figs.png_bytes(fig)[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_missing_column_is_one_clear_error(cl):
    from capturekit.errors import ArtifactError

    broken = {k: v for k, v in cl.items() if k != "est_r1_r2_quat_w"}
    with pytest.raises(ArtifactError, match="missing column 'est_r1_r2_quat_w'"):
        figs.pose_tracking([("run", broken)])
