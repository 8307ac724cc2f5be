"""Parquet tables with a documented schema: units and meanings travel in the file.

Each column's Arrow field carries ``unit`` and ``description`` metadata; the table carries
``capturekit.schema`` (the table's name and version) and any run metadata given.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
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


def write_table(
    path: Path,
    columns: Mapping[str, np.ndarray],
    specs: Sequence[ColumnSpec],
    schema_name: str,
    meta: Mapping[str, Any] | None = None,
) -> None:
    """Write columns atomically as Parquet (zstd), in the order of ``specs``."""
    schema = arrow_schema(specs, schema_name, meta or {})
    arrays = [
        pa.array([str(v) for v in columns[s.name]], type=pa.string())
        if s.dtype == "str"
        else pa.array(np.asarray(columns[s.name], dtype=s.dtype))
        for s in specs
    ]
    table = pa.Table.from_arrays(arrays, schema=schema)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_table(path: Path, schema_name: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Columns and run metadata of a table written by ``write_table``."""
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found") from None
    except (OSError, pa.ArrowException) as exc:
        raise ArtifactError(f"{path}: not a readable Parquet file ({exc})") from None
    raw = table.schema.metadata or {}
    found = raw.get(b"capturekit.schema", b"").decode()
    if found != schema_name:
        raise ArtifactError(f"{path}: expected a {schema_name} table, found {found or 'none'!r}")
    meta = json.loads(raw.get(b"capturekit.meta", b"{}").decode())
    return {name: table.column(name).to_numpy() for name in table.column_names}, meta


def write_truth(path: Path, truth: TruthTrajectory, meta: Mapping[str, Any] | None = None) -> None:
    """``truth.parquet``: one row per control step, columns of ``TruthTrajectory``."""
    write_table(path, truth.to_columns(), TruthTrajectory.column_specs(), TRUTH_SCHEMA, meta)


def read_truth(path: Path) -> tuple[TruthTrajectory, dict[str, Any]]:
    """Read ``truth.parquet`` back into a ``TruthTrajectory`` and its run metadata."""
    columns, meta = read_table(path, TRUTH_SCHEMA)
    missing = [s.name for s in TruthTrajectory.column_specs() if s.name not in columns]
    if missing:
        raise ArtifactError(f"{path}: missing column {missing[0]!r}")
    return TruthTrajectory.from_columns(columns), meta


def content_sha256(path: Path) -> str:
    """SHA-256 of a Parquet table's deterministic content: its schema name and run metadata,
    and the name, type and values of every column except the wall-clock timings
    (``is_timing_column``). Two runs of the same scenario and seed give the same hash even
    where the files' bytes differ by their timings."""
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found") from None
    except (OSError, pa.ArrowException) as exc:
        raise ArtifactError(f"{path}: not a readable Parquet file ({exc})") from None
    h = hashlib.sha256()
    raw = table.schema.metadata or {}
    for key in (b"capturekit.schema", b"capturekit.meta"):
        h.update(key + b"=" + raw.get(key, b"") + b"\n")
    for name in table.column_names:
        if is_timing_column(name):
            continue
        column = table.column(name)
        h.update(f"{name}:{column.type}:{len(column)}\n".encode())
        if pa.types.is_string(column.type) or pa.types.is_large_string(column.type):
            for value in column.to_pylist():
                b = b"\xff" if value is None else value.encode()
                h.update(len(b).to_bytes(8, "little") + b)
        else:
            values = np.ascontiguousarray(column.to_numpy(zero_copy_only=False))
            h.update(values.astype(values.dtype.newbyteorder("<"), copy=False).tobytes())
    return h.hexdigest()
