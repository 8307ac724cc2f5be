"""simulate → calibrate → render → measure on a short run."""

import numpy as np
import pytest

from capturekit.errors import ArtifactError
from capturekit.io.parquet import read_table
from capturekit.io.rosbag import read_pose_series
from capturekit.stages.measure import (
    MEASUREMENTS_SCHEMA,
    MeasureConfig,
    measure,
    measurement_columns,
)

pytest.importorskip("moderngl")
pytest.importorskip("dartpy")
pytest.importorskip("cv2")


def _gate_open_for_paper(sc, algorithm):
    """The paper's poses (Hough corners: 1σ 1–2 cm, degrees) are refused by the precision
    gate of vision.verify; open it to check their table and bag."""
    from dataclasses import replace

    if algorithm != "paper":
        return sc
    verify = replace(sc.vision.verify, max_position_std_m=1.0, max_attitude_std_deg=90.0)
    return replace(sc, vision=replace(sc.vision, verify=verify))


@pytest.mark.parametrize("algorithm", ["paper", "subpixel"])
def test_measurements_table_and_vision_bag(run, algorithm):
    sc, run_dir = run
    res = measure(
        MeasureConfig(_gate_open_for_paper(sc, algorithm), run_dir, algorithm, quiet=True)
    )
    assert res.frames == 9 and res.ok == 9
    cols, meta = read_table(run_dir / "measurements.parquet", MEASUREMENTS_SCHEMA)
    assert meta["algorithm"] == algorithm
    assert list(cols) == [s.name for s in measurement_columns()]
    np.testing.assert_array_equal(cols["available_ns"] - cols["stamp_ns"], 500_000_000)
    assert set(cols["status"]) == {"ok"}
    assert (cols["ms_total"] > 0).all()
    vision = read_pose_series(run_dir / "vision", "/vision/target_pose")
    truth = read_pose_series(run_dir / "vision", "/truth/target_pose")
    np.testing.assert_array_equal(vision.stamps_ns, truth.stamps_ns)
    assert vision.frame_id == truth.frame_id == "r1"
    err = np.abs(vision.positions_xyz - truth.positions_xyz).max()
    assert err < (0.06 if algorithm == "paper" else 0.012)
    np.testing.assert_allclose(vision.positions_xyz[:, 0], cols["r1_r2_position_x"])


def test_missing_calibration_is_a_clear_error(run, tmp_path):
    import shutil

    sc, run_dir = run
    other = tmp_path / "run"
    shutil.copytree(run_dir, other)
    (other / "calibration.json").unlink()
    with pytest.raises(ArtifactError, match="calibration.json"):
        measure(MeasureConfig(sc, other, "subpixel", quiet=True))


def test_our_error_figures_equal_evos(run):
    """evo (a test-only dependency) reads vision.bag and finds the same APE as we do."""
    evo_metrics = pytest.importorskip("evo.core.metrics")
    from evo.core import sync
    from evo.tools import file_interface
    from rosbags.rosbag2 import Reader

    from capturekit.core.mission.metrics import ape_rotation_rmse_deg, ape_translation_rmse
    from capturekit.core.spatial.frames import rotation_from_quat_wxyz, transform

    sc, run_dir = run
    measure(MeasureConfig(_gate_open_for_paper(sc, "paper"), run_dir, "paper", quiet=True))
    with Reader(run_dir / "vision") as reader:
        ref = file_interface.read_bag_trajectory(reader, "/truth/target_pose")
        est = file_interface.read_bag_trajectory(reader, "/vision/target_pose")
    ref, est = sync.associate_trajectories(ref, est)
    results = {}
    for relation in (
        evo_metrics.PoseRelation.translation_part,
        evo_metrics.PoseRelation.rotation_angle_deg,
    ):
        ape = evo_metrics.APE(relation)
        ape.process_data((ref, est))
        results[relation] = ape.get_statistic(evo_metrics.StatisticsType.rmse)
    cols, _ = read_table(run_dir / "measurements.parquet", MEASUREMENTS_SCHEMA)
    ok = cols["status"] == "ok"

    def stack(prefix, src):
        return np.stack(
            [
                transform(
                    rotation_from_quat_wxyz(
                        [src[f"{prefix}_quat_{c}"][i] for c in "wxyz"]
                    ).as_matrix(),
                    [src[f"{prefix}_position_{c}"][i] for c in "xyz"],
                )
                for i in np.nonzero(ok)[0]
            ]
        )

    frames, _ = read_table(run_dir / "frames.parquet", "capturekit.frames/1")
    T_meas, T_true = stack("r1_r2", cols), stack("r1_r2", frames)
    assert ape_translation_rmse(T_meas, T_true) == pytest.approx(
        results[evo_metrics.PoseRelation.translation_part], rel=1e-9, abs=1e-12
    )
    assert ape_rotation_rmse_deg(T_meas, T_true) == pytest.approx(
        results[evo_metrics.PoseRelation.rotation_angle_deg], rel=1e-6, abs=1e-9
    )
