import numpy as np
import pyarrow.parquet as pq
import pytest

from capturekit.core.mission.truth import TruthTrajectory
from capturekit.errors import ArtifactError
from capturekit.io.parquet import TRUTH_SCHEMA, read_table, read_truth, write_table, write_truth


def random_truth(n=7, seed=0):
    rng = np.random.default_rng(seed)
    kwargs = {}
    for name in TruthTrajectory.LAYOUT:
        width = (
            4
            if name.endswith("_wxyz")
            else 3
            if name.endswith("_xyz")
            else (6 if name.startswith("joint_") else 1)
        )
        kwargs[name] = rng.normal(size=n) if width == 1 else rng.normal(size=(n, width))
    return TruthTrajectory(**kwargs)


def test_truth_round_trip_with_documented_schema(tmp_path):
    truth = random_truth()
    path = tmp_path / "truth.parquet"
    write_truth(path, truth, {"seed": 3})
    again, meta = read_truth(path)
    for name in TruthTrajectory.LAYOUT:
        np.testing.assert_array_equal(getattr(again, name), getattr(truth, name))
    assert meta == {"seed": 3}
    schema = pq.read_schema(path)
    field = schema.field("r1_r2_position_x")
    assert field.metadata[b"unit"] == b"m"
    assert b"R2" in field.metadata[b"description"]
    assert schema.metadata[b"capturekit.schema"] == TRUTH_SCHEMA.encode()
    assert len(schema.names) == len(TruthTrajectory.column_specs())
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_pandas_reads_flat_columns(tmp_path):
    import pandas as pd

    write_truth(tmp_path / "t.parquet", random_truth(5))
    df = pd.read_parquet(tmp_path / "t.parquet")
    assert {"time", "base_quat_w", "joint_angle_6", "momentum_angular_z"} <= set(df.columns)
    assert len(df) == 5


def test_wrong_or_broken_files(tmp_path):
    with pytest.raises(ArtifactError, match="not found"):
        read_truth(tmp_path / "nope.parquet")
    (tmp_path / "junk.parquet").write_bytes(b"not parquet")
    with pytest.raises(ArtifactError, match="junk.parquet: not a readable Parquet"):
        read_truth(tmp_path / "junk.parquet")
    from capturekit.core.mission.truth import ColumnSpec

    write_table(
        tmp_path / "other.parquet", {"a": np.zeros(2)}, [ColumnSpec("a", "m", "x")], "other/1"
    )
    with pytest.raises(ArtifactError, match="expected a capturekit.truth/1 table"):
        read_truth(tmp_path / "other.parquet")
    cols, _ = read_table(tmp_path / "other.parquet", "other/1")
    assert list(cols) == ["a"]
