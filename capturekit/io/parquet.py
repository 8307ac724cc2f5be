"""Parquet tables with a documented schema: units and meanings travel in the file.

Each column's Arrow field carries ``unit`` and ``description`` metadata; the table carries
``capturekit.schema`` (the table's name and version) and any run metadata given.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from capturekit.core.mission.truth import ColumnSpec, TruthTrajectory
from capturekit.errors import ArtifactError
from capturekit.io.atomic import atomic_path

TRUTH_SCHEMA = "capturekit.truth/1"
TIMING_PREFIX = "ms_"
"""Columns named ``ms_*`` hold wall-clock timings (e.g. measurements.parquet's ``ms_total``):
they differ from run to run and are left out of a table's content hash."""


def is_timing_column(name: str) -> bool:
    """Whether a column holds wall-clock timings rather than results."""
    return name.startswith(TIMING_PREFIX)


def arrow_schema(
    specs: Sequence[ColumnSpec], schema_name: str, meta: Mapping[str, Any]
) -> pa.Schema:
    """Arrow schema of float64/int64/string columns with unit/description field metadata."""
    fields = [
        pa.field(
            s.name,
            pa.string() if s.dtype == "str" else pa.from_numpy_dtype(np.dtype(s.dtype)),
            nullable=False,
            metadata={"unit": s.unit, "description": s.description},
        )
        for s in specs
    ]
    table_meta = {"capturekit.schema": schema_name, "capturekit.meta": json.dumps(dict(meta))}
    return pa.schema(fields, metadata=table_meta)


class TableWriter:
    """Row groups of one table, written as they come (``open_table``)."""

    def __init__(self, writer: pq.ParquetWriter, specs: Sequence[ColumnSpec], schema: pa.Schema):
        self._writer, self._specs, self._schema = writer, specs, schema
        self.rows = 0

    def write(self, columns: Mapping[str, np.ndarray]) -> None:
        """One row group of ``columns`` (the table's columns, any number of rows)."""
        table = pa.Table.from_arrays(_arrays(columns, self._specs), schema=self._schema)
        self._writer.write_table(table)
        self.rows += table.num_rows


@contextlib.contextmanager
def open_table(
    path: Path,
    specs: Sequence[ColumnSpec],
    schema_name: str,
    meta: Mapping[str, Any] | None = None,
) -> Iterator[TableWriter]:
    """A table written in row groups, appearing at ``path`` (atomically) when complete:
    ``write_table``'s file, streamed, so memory does not grow with the table's length."""
    schema = arrow_schema(specs, schema_name, meta or {})
    with atomic_path(path) as tmp, pq.ParquetWriter(tmp, schema, compression="zstd") as w:
        yield TableWriter(w, specs, schema)


def _arrays(columns: Mapping[str, np.ndarray], specs: Sequence[ColumnSpec]) -> list[pa.Array]:
    return [
        pa.array([str(v) for v in columns[s.name]], type=pa.string())
        if s.dtype == "str"
        else pa.array(np.asarray(columns[s.name], dtype=s.dtype))
        for s in specs
    ]


def write_table(
    path: Path,
    columns: Mapping[str, np.ndarray],
    specs: Sequence[ColumnSpec],
    schema_name: str,
    meta: Mapping[str, Any] | None = None,
) -> None:
    """Write columns atomically as Parquet (zstd), in the order of ``specs``."""
    schema = arrow_schema(specs, schema_name, meta or {})
    table = pa.Table.from_arrays(_arrays(columns, specs), schema=schema)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def _arrow_type(spec: ColumnSpec) -> pa.DataType:
    return pa.string() if spec.dtype == "str" else pa.from_numpy_dtype(np.dtype(spec.dtype))


def _catalog_specs(schema_name: str) -> list[ColumnSpec] | None:
    from capturekit.io import catalog  # the catalog names each table's columns

    for a in catalog.CATALOG:
        if a.schema == schema_name and a.columns is not None:
            return a.column_specs()
    return None


def check_columns(path: Path, schema: pa.Schema, specs: Sequence[ColumnSpec]) -> None:
    """Every column of ``specs`` present with its type; ArtifactError naming the first not."""
    for spec in specs:
        index = schema.get_field_index(spec.name)
        if index < 0:
            raise ArtifactError(f"{path}: missing column {spec.name!r}")
        found, expected = schema.field(index).type, _arrow_type(spec)
        if not found.equals(expected) and not (
            pa.types.is_large_string(found) and spec.dtype == "str"
        ):
            raise ArtifactError(f"{path}: column {spec.name!r}: expected {expected}, got {found}")


def read_table(
    path: Path, schema_name: str, specs: Sequence[ColumnSpec] | None = None
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Columns and run metadata of a table written by ``write_table``, its columns and
    types checked against ``specs`` (default: the catalog's for ``schema_name``)."""
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found") from None
    except (OSError, pa.ArrowException) as exc:
        raise ArtifactError(f"{path}: not a readable Parquet file ({exc})") from None
    meta = _schema_and_meta(path, table.schema, schema_name, specs)
    return {name: table.column(name).to_numpy() for name in table.column_names}, meta


def same_content(a: Path, b: Path) -> bool:
    """Whether two Parquet files hold the same columns and values (NaN equal to NaN where
    both have it), whatever their metadata (a run's wall times)."""
    return bool(pq.read_table(a).to_pandas().equals(pq.read_table(b).to_pandas()))


def _schema_and_meta(
    path: Path, schema: pa.Schema, schema_name: str, specs: Sequence[ColumnSpec] | None
) -> dict[str, Any]:
    """``read_table``'s checks on a table's schema alone: its schema id, its run metadata
    (returned) and its columns and types."""
    raw = schema.metadata or {}
    try:
        found = raw.get(b"capturekit.schema", b"").decode("utf-8")
    except UnicodeDecodeError:
        found = "not UTF-8"
    if found != schema_name:
        raise ArtifactError(f"{path}: expected a {schema_name} table, found {found or 'none'!r}")
    try:
        meta = json.loads(raw.get(b"capturekit.meta", b"{}").decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: metadata capturekit.meta is not JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise ArtifactError(f"{path}: metadata capturekit.meta: expected a JSON object")
    specs = _catalog_specs(schema_name) if specs is None else specs
    if specs:
        check_columns(path, schema, specs)
    return meta


def _parquet_file(path: Path) -> pq.ParquetFile:
    try:
        return pq.ParquetFile(path)
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found") from None
    except (OSError, pa.ArrowException) as exc:
        raise ArtifactError(f"{path}: not a readable Parquet file ({exc})") from None


class ColumnTable(Mapping[str, np.ndarray]):
    """A table's columns, each read from its file when first used (``open_columns``):
    a reader of a long table holds only the columns it uses."""

    def __init__(self, path: Path, names: Sequence[str]) -> None:
        self.path = path
        self._names = list(names)
        self._read: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._read:
            if name not in self._names:
                raise KeyError(name)
            try:
                column = pq.read_table(self.path, columns=[name]).column(0)
            except (OSError, pa.ArrowException) as exc:
                raise ArtifactError(f"{self.path}: column {name!r} unreadable ({exc})") from None
            self._read[name] = column.to_numpy()
        return self._read[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._names

    def head(self, rows: int = 1) -> dict[str, np.ndarray]:
        """The table's first ``rows`` rows of every column, read without the rest of the
        file (a reader of one row of a long table keeps its memory flat)."""
        try:
            batches = pq.ParquetFile(self.path).iter_batches(batch_size=rows)
            batch = next(batches, None)
        except (OSError, pa.ArrowException) as exc:
            raise ArtifactError(f"{self.path}: first rows unreadable ({exc})") from None
        if batch is None:
            return {name: np.empty(0) for name in self._names}
        return {name: batch.column(name).to_numpy(zero_copy_only=False) for name in self._names}

    @property
    def columns_read(self) -> list[str]:
        """The columns read so far, in the order first used."""
        return list(self._read)


def open_columns(
    path: Path, schema_name: str, specs: Sequence[ColumnSpec] | None = None
) -> tuple[ColumnTable, dict[str, Any]]:
    """``read_table``, its columns read when first used: the schema, metadata and columns
    are checked from the file's footer now, the values read on demand (``ColumnTable``)."""
    pf = _parquet_file(path)
    meta = _schema_and_meta(path, pf.schema_arrow, schema_name, specs)
    return ColumnTable(path, pf.schema_arrow.names), meta


def iter_row_groups(
    path: Path,
    schema_name: str,
    specs: Sequence[ColumnSpec] | None = None,
    columns: Sequence[str] | None = None,
) -> tuple[Iterator[dict[str, np.ndarray]], dict[str, Any], int]:
    """A table's row groups one at a time (of ``columns``, default all), its run metadata
    and its row count: the schema checked as ``read_table`` checks it, the rows streamed
    so that memory is that of one row group, not of the table."""
    pf = _parquet_file(path)
    meta = _schema_and_meta(path, pf.schema_arrow, schema_name, specs)
    names = list(columns) if columns is not None else pf.schema_arrow.names

    def groups() -> Iterator[dict[str, np.ndarray]]:
        for k in range(pf.num_row_groups):
            try:
                table = pf.read_row_group(k, columns=names)
            except (OSError, pa.ArrowException) as exc:
                raise ArtifactError(f"{path}: row group {k} unreadable ({exc})") from None
            yield {name: table.column(name).to_numpy() for name in names}

    return groups(), meta, int(pf.metadata.num_rows)


def read_truth_every(path: Path, step: int) -> tuple[TruthTrajectory, dict[str, Any], int]:
    """Every ``step``-th row of ``truth.parquet`` from row 0 (the vision instants of a
    run), its run metadata and its row count, read a row group at a time: the truth's
    values checked finite as ``read_truth`` checks them, its memory that of the rows kept
    and one row group."""
    specs = TruthTrajectory.column_specs()
    names = [s.name for s in specs]
    groups, meta, n_rows = iter_row_groups(path, TRUTH_SCHEMA, specs, names)
    kept: list[dict[str, np.ndarray]] = []
    first = 0
    for cols in groups:
        rows = cols[names[0]].shape[0]
        check_finite(path, cols, names, row_offset=first)
        keep = np.arange(-first % step, rows, step)
        kept.append({name: cols[name][keep] for name in names})
        first += rows
    columns = {
        name: np.concatenate([k[name] for k in kept]) if kept else np.zeros(0) for name in names
    }
    return TruthTrajectory.from_columns(columns), meta, n_rows


def check_finite(
    path: Path, columns: Mapping[str, np.ndarray], names: Sequence[str], row_offset: int = 0
) -> None:
    """ArtifactError naming the first of ``names`` with a NaN or infinite value (rows
    counted from ``row_offset``: the first row of a row group)."""
    for name in names:
        values = columns[name]
        if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            row = row_offset + int(np.flatnonzero(~np.isfinite(values))[0])
            raise ArtifactError(f"{path}: column {name!r}: not finite at row {row}")


def write_truth(path: Path, truth: TruthTrajectory, meta: Mapping[str, Any] | None = None) -> None:
    """``truth.parquet``: one row per control step, columns of ``TruthTrajectory``."""
    write_table(path, truth.to_columns(), TruthTrajectory.column_specs(), TRUTH_SCHEMA, meta)


def read_truth(path: Path) -> tuple[TruthTrajectory, dict[str, Any]]:
    """Read ``truth.parquet`` back into a ``TruthTrajectory`` and its run metadata."""
    specs = TruthTrajectory.column_specs()
    columns, meta = read_table(path, TRUTH_SCHEMA, specs)
    check_finite(path, columns, [s.name for s in specs])
    return TruthTrajectory.from_columns(columns), meta


def content_sha256(path: Path) -> str:
    """SHA-256 of a Parquet table's deterministic content: its schema name and run metadata,
    and the name, type and values of every column except the wall-clock timings
    (``is_timing_column``). Two runs of the same scenario and seed give the same hash even
    where the files' bytes differ by their timings."""
    try:
        pf = pq.ParquetFile(path)
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found") from None
    except (OSError, pa.ArrowException) as exc:
        raise ArtifactError(f"{path}: not a readable Parquet file ({exc})") from None
    h = hashlib.sha256()
    raw = pf.schema_arrow.metadata or {}
    for key in (b"capturekit.schema", b"capturekit.meta"):
        h.update(key + b"=" + raw.get(key, b"") + b"\n")
    # One column at a time: memory stays that of one column, not of the whole table.
    for name in pf.schema_arrow.names:
        if is_timing_column(name):
            continue
        try:
            column = pf.read(columns=[name]).column(0)
        except (OSError, pa.ArrowException) as exc:
            raise ArtifactError(f"{path}: column {name!r} unreadable ({exc})") from None
        h.update(f"{name}:{column.type}:{len(column)}\n".encode())
        if pa.types.is_string(column.type) or pa.types.is_large_string(column.type):
            for value in column.to_pylist():
                b = b"\xff" if value is None else value.encode()
                h.update(len(b).to_bytes(8, "little") + b)
        else:
            values = np.ascontiguousarray(column.to_numpy(zero_copy_only=False))
            h.update(values.astype(values.dtype.newbyteorder("<"), copy=False).tobytes())
    return h.hexdigest()
