"""Typed, validated construction of frozen dataclasses from plain mappings.

Scenario and pipeline parameters arrive as nested dicts (from TOML); ``build`` turns such a
dict into a tree of frozen dataclasses, and every error names the dotted key and the value:
``chaser.initial.position: expected 3 numbers, got [1, 2]``.

A field declares its constraints with ``param(...)`` metadata: bounds, vector shape.
Supported field types: ``float``, ``int``, ``bool``, ``str``, ``Enum`` subclasses,
fixed-shape numeric vectors and matrices (``tuple[float, ...]`` with ``shape=``),
nested dataclasses and tuples of dataclasses. A class with a ``from_plain(value, key)``
classmethod builds itself (a record whose keys depend on one of its values, such as a
target feature's ``kind``); a dataclass with a ``prepare_plain(data, prefix)`` classmethod
rewrites its table before it is built (an older form of its keys), and a ``finish_plain(table)``
method gives ``to_plain`` the form to write back.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

import numpy as np

from capturekit.errors import ScenarioError

T = TypeVar("T")

Vec3 = tuple[float, ...]

_MISSING = dataclasses.MISSING


def param(
    default: Any = _MISSING,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    shape: tuple[int, ...] | None = None,
    count: int | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with validation metadata (bounds apply to every element)."""
    meta = {"ge": ge, "gt": gt, "le": le, "lt": lt, "shape": shape, "count": count, "doc": doc}
    if default is _MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, list | dict):
        raise TypeError("use tuples for defaults")
    return dataclasses.field(default=default, metadata=meta)


def _fmt(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _fail(key: str, message: str, value: Any) -> ScenarioError:
    return ScenarioError(f"{key}: {message}, got {_fmt(value)}")


def _check_bounds(key: str, x: float, meta: Mapping[str, Any], shown: Any) -> None:
    if not math.isfinite(x):
        raise _fail(key, "expected a finite number", shown)
    for name, ok, word in (
        ("ge", lambda b: x >= b, ">="),
        ("gt", lambda b: x > b, ">"),
        ("le", lambda b: x <= b, "<="),
        ("lt", lambda b: x < b, "<"),
    ):
        bound = meta.get(name)
        if bound is not None and not ok(bound):
            raise _fail(key, f"expected a value {word} {bound}", shown)


def _number(key: str, value: Any, meta: Mapping[str, Any], shown: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(key, "expected a number", shown)
    x = float(value)
    _check_bounds(key, x, meta, shown)
    return x


def _array(key: str, value: Any, shape: tuple[int, ...], meta: Mapping[str, Any]) -> Any:
    if len(shape) == 1:
        if not isinstance(value, list | tuple) or len(value) != shape[0]:
            raise _fail(key, f"expected {shape[0]} numbers", value)
        return tuple(_number(key, v, meta, value) for v in value)
    if not isinstance(value, list | tuple) or len(value) != shape[0]:
        raise _fail(key, f"expected a {'x'.join(map(str, shape))} matrix", value)
    return tuple(_array(key, row, shape[1:], meta) for row in value)


def _convert(key: str, tp: Any, value: Any, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(key, args[0], value, meta)
    from_plain = getattr(tp, "from_plain", None) if isinstance(tp, type) else None
    if from_plain is not None:
        return from_plain(value, key)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return build(tp, value, key)
    if origin is tuple:
        (item_tp, _ellipsis) = typing.get_args(tp)
        shape = meta.get("shape")
        if shape is not None:
            return _array(key, value, shape, meta)
        if not isinstance(value, list | tuple):
            raise _fail(key, "expected a list", value)
        count = meta.get("count")
        if count is not None and len(value) != count:
            raise _fail(key, f"expected {count} entries", f"{len(value)} entries")
        return tuple(_convert(f"{key}[{i}]", item_tp, v, meta) for i, v in enumerate(value))
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        allowed = [m.value for m in tp]
        if value not in allowed:
            raise _fail(key, f"expected one of {allowed}", value)
        return tp(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise _fail(key, "expected true or false", value)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(key, "expected an integer", value)
        _check_bounds(key, float(value), meta, value)
        return value
    if tp is float:
        return _number(key, value, meta, value)
    if tp is str:
        if not isinstance(value, str):
            raise _fail(key, "expected a string", value)
        return value
    raise TypeError(f"unsupported field type {tp!r} at {key}")


def build(cls: type[T], data: Any, prefix: str = "") -> T:
    """Build dataclass ``cls`` from a mapping, validating every key and value."""
    where = prefix or "scenario"
    if not isinstance(data, Mapping):
        raise _fail(where, "expected a table", data)
    prepare = getattr(cls, "prepare_plain", None)
    if prepare is not None:
        data = prepare(data, prefix)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ScenarioError(f"{key}: unknown key (known here: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in data:
            has_default = f.default is not _MISSING or f.default_factory is not _MISSING
            if not has_default:
                raise ScenarioError(f"{key}: missing required key")
            continue
        kwargs[name] = _convert(key, hints[name], data[name], f.metadata)
    obj = cls(**kwargs)
    check = getattr(obj, "validate", None)
    if callable(check):
        check(prefix)
    return obj


def to_plain(obj: Any) -> Any:
    """The inverse of ``build``: plain dicts, lists and scalars (TOML- and JSON-ready)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {
            f.name: to_plain(getattr(obj, f.name))
            for f in dataclasses.fields(obj)
            if getattr(obj, f.name) is not None
        }
        finish = getattr(obj, "finish_plain", None)  # a record's own form of its table
        return finish(out) if finish is not None else out
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    return obj


def inertia_matrix(moments: Vec3, products: Vec3) -> np.ndarray:
    """3×3 inertia tensor from (Ixx, Iyy, Izz) and tensor entries (Ixy, Ixz, Iyz)."""
    ixx, iyy, izz = moments
    ixy, ixz, iyz = products
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)


def check_inertia(key: str, moments: Vec3, products: Vec3) -> None:
    """Raise ``ScenarioError`` unless the inertia tensor at ``key`` is positive definite."""
    eig = np.linalg.eigvalsh(inertia_matrix(moments, products))
    if eig.min() <= 0.0:
        raise ScenarioError(f"{key}: inertia tensor is not positive definite, got {list(moments)}")
    # The triangle inequality is not enforced: Table I's B4 (Ixx 1.2329 > Iyy + Izz) breaks
    # it, and the paper's numbers are the specification (docs/arm.md).


# ---- dotted keys (``a.b.c``, ``a.links[2].mass``) into nested dicts ---------------------


def _dotted_parts(dotted_key: str) -> list[tuple[str, int | None]]:
    parts = dotted_key.split(".")
    if not dotted_key or any(not p for p in parts):
        raise ScenarioError(f"{dotted_key!r}: expected a dotted key such as orbit.model")
    out: list[tuple[str, int | None]] = []
    for part in parts:
        if not part.endswith("]"):
            out.append((part, None))
            continue
        name, _, idx = part[:-1].partition("[")
        try:
            out.append((name, int(idx)))
        except ValueError:
            raise ScenarioError(f"{dotted_key}: bad index [{idx}]") from None
    return out


def get_dotted(data: Mapping[str, Any], dotted_key: str) -> Any:
    """The value at ``dotted_key`` of a nested dict; ``KeyError(dotted_key)`` if there is none
    (``ScenarioError`` if the key is malformed)."""
    node: Any = data
    for name, index in _dotted_parts(dotted_key):
        if not isinstance(node, Mapping) or name not in node:
            raise KeyError(dotted_key)
        node = node[name]
        if index is not None:
            if not isinstance(node, list) or not -len(node) <= index < len(node):
                raise KeyError(dotted_key)
            node = node[index]
    return node


def set_dotted(data: dict[str, Any], dotted_key: str, value: Any) -> None:
    """Set ``dotted_key`` in a nested dict in place, creating missing tables (not list
    entries); ``ScenarioError`` where the path runs through a value or a missing entry."""
    parts = _dotted_parts(dotted_key)
    node: Any = data
    for i, (name, index) in enumerate(parts):
        last = i == len(parts) - 1
        if index is None:
            if last:
                node[name] = value
                return
            child = node.setdefault(name, {})
            if not isinstance(child, dict):
                shown = ".".join(dotted_key.split(".")[: i + 1])
                raise ScenarioError(f"{shown}: is a value, not a table")
            node = child
        else:
            seq = node.get(name)
            if not isinstance(seq, list) or not -len(seq) <= index < len(seq):
                raise ScenarioError(f"{dotted_key}: no entry [{index}] in {name}")
            if last:
                seq[index] = value
                return
            node = seq[index]
