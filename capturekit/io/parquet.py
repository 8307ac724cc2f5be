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
    raw = table.schema.metadata or {}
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
        check_columns(path, table.schema, specs)
    return {name: table.column(name).to_numpy() for name in table.column_names}, meta


def check_finite(path: Path, columns: Mapping[str, np.ndarray], names: Sequence[str]) -> None:
    """ArtifactError naming the first of ``names`` with a NaN or infinite value."""
    for name in names:
        values = columns[name]
        if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            row = int(np.flatnonzero(~np.isfinite(values))[0])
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
