import numpy as np
import pyarrow.parquet as pq
import pytest

from capturekit.core.mission.truth import ColumnSpec, TruthTrajectory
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


def test_open_columns_checks_now_and_reads_each_column_when_used(tmp_path):
    """``open_columns``: the schema, metadata and columns are checked from the footer
    when the table is opened; each column is read when first used, equal to
    ``read_table``'s; a damaged column is one ArtifactError naming it."""
    import pyarrow.parquet as pq

    from capturekit.io.parquet import open_columns, read_table

    specs = [ColumnSpec("a", "m", "x"), ColumnSpec("b", "", "y", "str")]
    path = tmp_path / "t.parquet"
    write_table(path, {"a": np.arange(3.0), "b": np.array(["p", "q", "r"])}, specs, "s/1", {"k": 2})
    table, meta = open_columns(path, "s/1", specs)
    assert meta == {"k": 2} and list(table) == ["a", "b"] and len(table) == 2
    assert "a" in table and "c" not in table and table.columns_read == []
    whole, _ = read_table(path, "s/1", specs)
    np.testing.assert_array_equal(table["a"], whole["a"])
    assert table.columns_read == ["a"]  # only what was used
    assert table["b"].tolist() == whole["b"].tolist() == ["p", "q", "r"]
    with pytest.raises(KeyError):
        table["c"]
    with pytest.raises(ArtifactError, match="missing column 'c'"):
        open_columns(path, "s/1", [*specs, ColumnSpec("c", "", "z")])
    with pytest.raises(ArtifactError, match="expected a other/1 table"):
        open_columns(path, "other/1", specs)
    later, _ = open_columns(path, "s/1", specs)
    pq.write_table(pq.read_table(path).drop_columns(["b"]), path)  # changed since opened
    with pytest.raises(ArtifactError, match=r"t.parquet: column 'b' unreadable"):
        later["b"]


def test_column_table_head_reads_the_first_rows_only(tmp_path):
    """``ColumnTable.head``: the first rows of every column, equal to the whole table's,
    without reading (or caching) any whole column."""
    from capturekit.io.parquet import open_columns

    specs = [ColumnSpec("a", "m", "x"), ColumnSpec("b", "", "y", "str")]
    path = tmp_path / "t.parquet"
    n = 50_000
    cols = {"a": np.arange(n, dtype=float), "b": np.array([f"r{k}" for k in range(n)])}
    write_table(path, cols, specs, "s/1")
    table, _ = open_columns(path, "s/1", specs)
    for rows in (1, 3):
        head = table.head(rows)
        assert list(head) == ["a", "b"]
        np.testing.assert_array_equal(head["a"], cols["a"][:rows])
        assert head["b"].tolist() == cols["b"][:rows].tolist()
    assert table.columns_read == []
    empty = tmp_path / "e.parquet"
    write_table(empty, {"a": np.zeros(0), "b": np.array([], dtype=str)}, specs, "s/1")
    assert {k: len(v) for k, v in open_columns(empty, "s/1", specs)[0].head().items()} == {
        "a": 0,
        "b": 0,
    }


def test_same_content_ignores_metadata_and_matches_nan_to_nan(tmp_path):
    from capturekit.io.parquet import same_content

    truth = random_truth(6, seed=4)
    truth.time_s[2] = np.nan
    write_truth(tmp_path / "a.parquet", truth, {"wall_s": 1.0})
    write_truth(tmp_path / "b.parquet", truth, {"wall_s": 2.0})
    assert same_content(tmp_path / "a.parquet", tmp_path / "b.parquet")
    truth.time_s[3] = np.nextafter(truth.time_s[3], np.inf)  # one ulp
    write_truth(tmp_path / "c.parquet", truth)
    assert not same_content(tmp_path / "a.parquet", tmp_path / "c.parquet")
