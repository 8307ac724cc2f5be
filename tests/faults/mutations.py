"""Hostile but realistic damage to a run folder's artifacts, one function per kind."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

Mutation = Callable[[Path], None]


def write_bytes(name: str, data: bytes) -> Mutation:
    def mutate(run: Path) -> None:
        (run / name).write_bytes(data)

    return mutate


def truncate(name: str, keep: float = 0.5) -> Mutation:
    def mutate(run: Path) -> None:
        data = (run / name).read_bytes()
        (run / name).write_bytes(data[: int(len(data) * keep)])

    return mutate


def remove(name: str) -> Mutation:
    def mutate(run: Path) -> None:
        path = run / name
        if path.is_dir():
            for p in sorted(path.rglob("*"), reverse=True):
                p.unlink() if p.is_file() else p.rmdir()
            path.rmdir()
        else:
            path.unlink()

    return mutate


def _rewrite_table(name: str, edit: Callable[[pa.Table], pa.Table]) -> Mutation:
    def mutate(run: Path) -> None:
        path = run / name
        pq.write_table(edit(pq.read_table(path)), path)

    return mutate


def drop_column(name: str, column: str) -> Mutation:
    return _rewrite_table(name, lambda t: t.drop_columns([column]))


def rename_column(name: str, column: str) -> Mutation:
    return _rewrite_table(
        name,
        lambda t: t.rename_columns(
            [f"{c}_old" if c == column else c for c in t.column_names]
        ).replace_schema_metadata(t.schema.metadata),
    )


def retype_column(name: str, column: str) -> Mutation:
    def edit(t: pa.Table) -> pa.Table:
        i = t.column_names.index(column)
        return t.set_column(i, column, pa.array([str(v) for v in t.column(i).to_pylist()]))

    return _rewrite_table(name, edit)


def set_value(name: str, column: str, value: float) -> Mutation:
    def edit(t: pa.Table) -> pa.Table:
        i = t.column_names.index(column)
        values = np.asarray(t.column(i).to_numpy(), dtype=float).copy()
        values[len(values) // 2] = value
        field = t.schema.field(i)
        return t.set_column(i, field, pa.array(values, type=field.type))

    return _rewrite_table(name, edit)


def table_meta(name: str, key: bytes, value: bytes) -> Mutation:
    return _rewrite_table(
        name, lambda t: t.replace_schema_metadata({**t.schema.metadata, key: value})
    )


def empty_table(name: str) -> Mutation:
    return _rewrite_table(name, lambda t: t.slice(0, 0))


def edit_json(name: str, edit: Callable[[dict], object]) -> Mutation:
    def mutate(run: Path) -> None:
        path = run / name
        data = json.loads(path.read_text())
        new = edit(data)
        path.write_text(json.dumps(data if new is None else new))

    return mutate


def set_key(name: str, keys: str, value: object) -> Mutation:
    def edit(data: dict) -> None:
        node = data
        *parents, last = keys.split(".")
        for k in parents:
            node = node[k]
        node[last] = value

    return edit_json(name, edit)


def delete_key(name: str, key: str) -> Mutation:
    return edit_json(name, lambda d: d.pop(key) and None)


def flip_bytes(name: str, at: float = 0.5, count: int = 64) -> Mutation:
    def mutate(run: Path) -> None:
        path = run / name
        data = bytearray(path.read_bytes())
        start = int(len(data) * at)
        for k in range(start, min(start + count, len(data))):
            data[k] ^= 0xFF
        path.write_bytes(bytes(data))

    return mutate


def mcap_record_length(name: str, chunk: int = 1) -> Mutation:
    """Overwrite the length field of the first record inside the ``chunk``-th MCAP chunk
    (uncompressed chunks, as the bags are written): damage mid-stream."""

    def mutate(run: Path) -> None:
        path = run / name
        data = bytearray(path.read_bytes())
        offset, seen = 8, -1
        while True:
            opcode = data[offset]
            (length,) = struct.unpack_from("<Q", data, offset + 1)
            if opcode == 0x06:
                seen += 1
                if seen == chunk:
                    break
            offset += 9 + length
        content = offset + 9 + 8 + 8 + 8 + 4  # start and end time, size, crc
        (n,) = struct.unpack_from("<I", data, content)
        records = content + 4 + n + 8  # after the compression name and records length
        struct.pack_into("<Q", data, records + 1, 1 << 40)
        path.write_bytes(bytes(data))

    return mutate


def add_file(name: str, data: bytes) -> Mutation:
    return write_bytes(name, data)


def both(*mutations: Mutation) -> Mutation:
    """The mutations one after the other."""

    def mutate(run: Path) -> None:
        for m in mutations:
            m(run)

    return mutate


def events_with(key: str, value: object) -> Mutation:
    """A valid events.json (a synthetic run's) with ``key`` set to ``value``."""

    def mutate(run: Path) -> None:
        from tests.core.mission.example_events import example_events

        data = example_events("cpc", 19.0).to_dict()
        data[key] = value
        (run / "events.json").write_text(json.dumps(data))

    return mutate


def imported(folder: str = "imported") -> Mutation:
    """``capturekit import`` of the run's images into ``run/folder``."""

    def mutate(run: Path) -> None:
        from tests.faults.conftest import import_into

        import_into(run, folder)

    return mutate
