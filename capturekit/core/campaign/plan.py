"""Run plans: a run's seed and sampled values as scenario overrides (``--set KEY=VALUE``)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from capturekit.core.campaign.dispersion import Apply, Derived, Dispersion, Distribution, Value
from capturekit.core.campaign.spec import CampaignSpec, RunPlan
from capturekit.errors import ScenarioError

SEED_STREAM = 0x5EED
"""Entropy word of a run's scenario-seed stream: SeedSequence([seed, index, SEED_STREAM])."""


def get_value(data: Mapping[str, Any], dotted_key: str) -> Any:
    """The value at ``a.b.c`` or ``a.links[2].mass`` of a nested dict (KeyError if none)."""
    node: Any = data
    for part in dotted_key.split("."):
        name, _, idx = part.partition("[")
        if not isinstance(node, Mapping) or name not in node:
            raise KeyError(dotted_key)
        node = node[name]
        if idx:
            i = int(idx.rstrip("]"))
            if not isinstance(node, list) or not -len(node) <= i < len(node):
                raise KeyError(dotted_key)
            node = node[i]
    return node


def toml_value(value: Any) -> str:
    """A TOML literal that parses back to exactly ``value`` (floats by ``repr``, the
    shortest string that round-trips)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML literal for {value!r}")


def override(key: str, value: Any) -> str:
    """``key=VALUE``, the form of the CLI's ``--set``."""
    return f"{key}={toml_value(value)}"


def run_seed(seed: int, index: int) -> int:
    """The scenario seed of run ``index`` (its image noise and calibration streams)."""
    state = np.random.SeedSequence([seed, index, SEED_STREAM]).generate_state(1, np.uint32)
    return int(state[0])


def check_against(spec: CampaignSpec, base: Mapping[str, Any]) -> None:
    """Every dispersion names an existing scenario value of matching shape and type."""
    for i, d in enumerate(spec.dispersions):
        where = f"dispersions[{i}] ({d.name})"
        if d.derived is not None:
            continue
        assert d.key is not None
        try:
            current = get_value(base, d.key)
        except (KeyError, ValueError):
            raise ScenarioError(f"{where}: {d.key}: no such key in the base scenario") from None
        if isinstance(current, Mapping):
            raise ScenarioError(f"{where}: {d.key}: is a table, not a value")
        if d.distribution is Distribution.CHOICE:
            continue
        is_vec = isinstance(current, list)
        numeric = (
            all(isinstance(v, int | float) and not isinstance(v, bool) for v in current)
            if is_vec
            else isinstance(current, int | float) and not isinstance(current, bool)
        )
        if not numeric:
            raise ScenarioError(
                f"{where}: {d.key}: a {d.distribution.value} draw needs a numeric value, "
                f"the base scenario has {current!r}"
            )
        if is_vec and d.size is not None and d.size != len(current):
            raise ScenarioError(
                f"{where}: {d.key}: expected {len(current)} elements per draw "
                f"(the value's), got {d.size}"
            )
        if not is_vec and d.size is not None:
            raise ScenarioError(f"{where}: {d.key}: a scalar value needs a scalar draw")
        if is_vec and d.size is None and d.apply is Apply.VALUE:
            raise ScenarioError(
                f"{where}: {d.key}: apply = 'value' on a vector needs {len(current)} elements"
            )


def _combine(d: Dispersion, base_value: Any, draw: Value) -> Any:
    """The scenario value of a numeric draw."""
    if d.apply is Apply.VALUE:
        return draw
    x = np.atleast_1d(np.asarray(draw, float))
    b = np.asarray(base_value, float)
    y = b + x if d.apply is Apply.OFFSET else b * x
    if b.ndim == 0:
        return float(y[0])
    return [float(v) for v in y]


def _derived_overrides(d: Dispersion, base: Mapping[str, Any], scale: float) -> list[str]:
    if d.derived is Derived.FOCAL_SCALE:
        fov = float(get_value(base, "cameras.fov_deg"))
        new = 2.0 * math.degrees(math.atan(math.tan(math.radians(fov) / 2.0) / scale))
        return [override("cameras.fov_deg", new)]
    left = np.asarray(get_value(base, "cameras.base_left.position"), float)
    right = np.asarray(get_value(base, "cameras.base_right.position"), float)
    mid = 0.5 * (left + right)
    return [
        override("cameras.base_left.position", [float(v) for v in mid + scale * (left - mid)]),
        override("cameras.base_right.position", [float(v) for v in mid + scale * (right - mid)]),
    ]


def plan_run(spec: CampaignSpec, base: Mapping[str, Any], index: int) -> RunPlan:
    """Run ``index``'s parameters; ``base`` is the resolved base scenario as a plain dict,
    the campaign's own overrides applied."""
    seed = run_seed(spec.meta.seed, index)
    overrides = [*spec.meta.overrides, override("scenario.seed", seed)]
    drift: list[str] = []
    values: list[tuple[str, Value]] = []
    for d in spec.dispersions:
        draw = d.draw(d.stream(spec.meta.seed, index))
        values.append((d.name, draw))
        if d.derived is not None:
            if isinstance(draw, tuple | str | bool):  # parse_dispersion makes it a float
                raise ScenarioError(f"{d.name}: expected a scalar scale factor")
            out = _derived_overrides(d, base, float(draw))
        else:
            assert d.key is not None
            value = draw
            if d.distribution is not Distribution.CHOICE:
                value = _combine(d, get_value(base, d.key), draw)
            out = [override(d.key, value)]
        (drift if d.drift else overrides).extend(out)
    return RunPlan(index, seed, tuple(values), tuple(overrides), tuple(drift))
