"""Dispersions: one distribution over a scenario value or a derived camera parameter,
its random stream and its draws, and the validation of a ``[[dispersions]]`` table."""

from __future__ import annotations

import enum
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from capturekit.errors import ScenarioError

Value = float | int | bool | str | tuple[float, ...]
"""A sampled value: a number, a flag, a word, or a vector of numbers."""

MAX_REDRAWS = 1000
"""Truncated normals redraw at most this many times before giving up (a bad ``truncate``)."""


class Distribution(enum.Enum):
    NORMAL = "normal"  # mean, sigma (per element), optional truncation at k sigma
    UNIFORM = "uniform"  # low, high (per element)
    CHOICE = "choice"  # values, optional weights


class Apply(enum.Enum):
    """How a numeric draw becomes the scenario value."""

    OFFSET = "offset"  # base value + draw (default of normal and uniform)
    SCALE = "scale"  # base value × draw
    VALUE = "value"  # the draw itself


class Derived(enum.Enum):
    """Camera parameters that are not scenario keys; each maps one scale factor to
    overrides of the scenario's camera keys."""

    FOCAL_SCALE = "focal_scale"  # focal length × s, all four cameras: cameras.fov_deg
    BASELINE_SCALE = "baseline_scale"  # base pair's separation × s about its midpoint


@dataclass(frozen=True)
class Dispersion:
    """One distribution over a scenario value (``key``) or a derived camera parameter."""

    name: str
    key: str | None
    derived: Derived | None
    distribution: Distribution
    apply: Apply
    drift: bool
    size: int | None  # elements of a numeric draw; None: a scalar
    mean: tuple[float, ...] = ()
    sigma: tuple[float, ...] = ()
    truncate: float | None = None
    low: tuple[float, ...] = ()
    high: tuple[float, ...] = ()
    values: tuple[Any, ...] = ()
    weights: tuple[float, ...] = ()

    @property
    def target(self) -> str:
        """What it disperses, for messages: the key or ``derived:NAME``."""
        return self.key if self.key is not None else f"derived:{self.derived.value}"  # type: ignore[union-attr]

    def stream(self, seed: int, index: int) -> np.random.Generator:
        """This dispersion's random stream in run ``index``."""
        word = zlib.crc32(self.name.encode("utf-8"))
        return np.random.default_rng(np.random.SeedSequence([seed, index, word]))

    def draw(self, rng: np.random.Generator) -> Value:
        """One draw: a float, a vector (tuple) or one of the choice values."""
        if self.distribution is Distribution.CHOICE:
            p = np.asarray(self.weights, float) if self.weights else None
            if p is not None:
                p = p / p.sum()
            return _plain(self.values[int(rng.choice(len(self.values), p=p))])
        n = self.size or 1
        if self.distribution is Distribution.UNIFORM:
            x = rng.uniform(np.asarray(self.low, float), np.asarray(self.high, float), size=n)
        else:
            mu, sd = np.asarray(self.mean, float), np.asarray(self.sigma, float)
            z = rng.standard_normal(n)
            if self.truncate is not None:
                for _ in range(MAX_REDRAWS):
                    bad = np.abs(z) > self.truncate
                    if not bad.any():
                        break
                    z[bad] = rng.standard_normal(int(bad.sum()))
            x = mu + sd * z
        return float(x[0]) if self.size is None else tuple(float(v) for v in x)


def _where(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _numbers(key: str, value: Any) -> tuple[tuple[float, ...], bool]:
    """A number or a list of numbers, as a tuple and whether it was a scalar."""
    scalar = not isinstance(value, list | tuple)
    items = [value] if scalar else list(value)
    out = []
    for v in items:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ScenarioError(f"{key}: expected a finite number or a list of them, got {value!r}")
        out.append(float(v))
    if not out:
        raise ScenarioError(f"{key}: expected at least one number, got {value!r}")
    return tuple(out), scalar


_FIELDS = {
    "name",
    "key",
    "derived",
    "distribution",
    "apply",
    "drift",
    "mean",
    "sigma",
    "truncate",
    "low",
    "high",
    "values",
    "weights",
}


def parse_dispersion(data: Any, where: str) -> Dispersion:
    """Validate one ``[[dispersions]]`` table; errors name ``where`` and the key."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{where}: expected a table, got {data!r}")
    unknown = sorted(set(data) - _FIELDS)
    if unknown:
        raise ScenarioError(
            f"{_where(where, unknown[0])}: unknown key (known here: {', '.join(sorted(_FIELDS))})"
        )
    key, derived, name = _parse_target(data, where)
    kinds = [d.value for d in Distribution]
    if data.get("distribution") not in kinds:
        raise ScenarioError(
            f"{_where(where, 'distribution')}: expected one of {kinds}, got "
            f"{data.get('distribution')!r}"
        )
    dist = Distribution(data["distribution"])
    drift = data.get("drift", derived is not None)
    if not isinstance(drift, bool):
        raise ScenarioError(f"{_where(where, 'drift')}: expected true or false, got {drift!r}")
    head = _Head(name, key, derived, dist, drift)
    if dist is Distribution.CHOICE:
        return _parse_choice(data, where, head)
    _forbid(data, where, dist, "values", "weights")
    apply = _parse_apply(data, where, derived)
    if dist is Distribution.UNIFORM:
        return _parse_uniform(data, where, head, apply)
    return _parse_normal(data, where, head, apply)


@dataclass(frozen=True)
class _Head:
    """What every distribution's table says: its name, target and kind."""

    name: str
    key: str | None
    derived: Derived | None
    distribution: Distribution
    drift: bool


def _parse_target(data: Mapping[str, Any], where: str) -> tuple[str | None, Derived | None, str]:
    """The scenario ``key`` or the ``derived`` parameter (exactly one), and the name."""
    key, derived_raw = data.get("key"), data.get("derived")
    if (key is None) == (derived_raw is None):
        raise ScenarioError(f"{where}: expected exactly one of 'key' or 'derived'")
    derived = None
    if key is not None and (not isinstance(key, str) or not key):
        raise ScenarioError(f"{_where(where, 'key')}: expected a dotted scenario key, got {key!r}")
    if derived_raw is not None:
        allowed = [d.value for d in Derived]
        if derived_raw not in allowed:
            raise ScenarioError(
                f"{_where(where, 'derived')}: expected one of {allowed}, got {derived_raw!r}"
            )
        derived = Derived(derived_raw)
    default_name = "".join(c if c.isalnum() or c in "_-" else "_" for c in str(key or derived_raw))
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "_-" for c in name):
        raise ScenarioError(
            f"{_where(where, 'name')}: expected a word (letters, digits, _ or -), got {name!r}"
        )
    return key, derived, name


def _forbid(data: Mapping[str, Any], where: str, dist: Distribution, *names: str) -> None:
    for n in names:
        if n in data:
            raise ScenarioError(
                f"{_where(where, n)}: not a parameter of a {dist.value} distribution"
            )


def _parse_choice(data: Mapping[str, Any], where: str, head: _Head) -> Dispersion:
    _forbid(data, where, head.distribution, "mean", "sigma", "truncate", "low", "high", "apply")
    if head.derived is not None:
        raise ScenarioError(f"{_where(where, 'derived')}: expected a numeric distribution")
    values = data.get("values")
    if not isinstance(values, list) or not values:
        raise ScenarioError(f"{_where(where, 'values')}: expected a non-empty list")
    weights: tuple[float, ...] = ()
    if "weights" in data:
        weights, _ = _numbers(_where(where, "weights"), data["weights"])
        if len(weights) != len(values) or min(weights) < 0.0 or sum(weights) <= 0.0:
            raise ScenarioError(
                f"{_where(where, 'weights')}: expected {len(values)} non-negative weights "
                f"with a positive sum, got {data['weights']!r}"
            )
    return Dispersion(
        head.name,
        head.key,
        None,
        head.distribution,
        Apply.VALUE,
        head.drift,
        None,
        values=tuple(values),
        weights=weights,
    )


def _parse_apply(data: Mapping[str, Any], where: str, derived: Derived | None) -> Apply:
    apply_raw = data.get("apply", "scale" if derived is not None else "offset")
    allowed_apply = [a.value for a in Apply]
    if apply_raw not in allowed_apply:
        raise ScenarioError(
            f"{_where(where, 'apply')}: expected one of {allowed_apply}, got {apply_raw!r}"
        )
    apply = Apply(apply_raw)
    if derived is not None and apply is not Apply.SCALE:
        raise ScenarioError(
            f"{_where(where, 'apply')}: a derived parameter is a scale factor: expected 'scale'"
        )
    return apply


def _parse_uniform(data: Mapping[str, Any], where: str, head: _Head, apply: Apply) -> Dispersion:
    _forbid(data, where, head.distribution, "mean", "sigma", "truncate")
    for n in ("low", "high"):
        if n not in data:
            raise ScenarioError(f"{_where(where, n)}: missing required key")
    low, s1 = _numbers(_where(where, "low"), data["low"])
    high, s2 = _numbers(_where(where, "high"), data["high"])
    if len(low) != len(high) or s1 != s2:
        raise ScenarioError(f"{_where(where, 'high')}: expected the shape of 'low'")
    if any(h < lo for lo, h in zip(low, high, strict=True)):
        raise ScenarioError(f"{_where(where, 'high')}: expected values >= low, got {high}")
    size = None if s1 else len(low)
    return Dispersion(
        head.name,
        head.key,
        head.derived,
        head.distribution,
        apply,
        head.drift,
        size,
        low=low,
        high=high,
    )


def _parse_normal(data: Mapping[str, Any], where: str, head: _Head, apply: Apply) -> Dispersion:
    _forbid(data, where, head.distribution, "low", "high")
    if "sigma" not in data:
        raise ScenarioError(f"{_where(where, 'sigma')}: missing required key")
    sigma, scalar = _numbers(_where(where, "sigma"), data["sigma"])
    if min(sigma) < 0.0:
        raise ScenarioError(f"{_where(where, 'sigma')}: expected values >= 0, got {data['sigma']}")
    default_mean = 1.0 if apply is Apply.SCALE else 0.0
    mean, m_scalar = _numbers(_where(where, "mean"), data.get("mean", default_mean))
    if m_scalar and not scalar:
        mean = mean * len(sigma)
    elif len(mean) != len(sigma) or m_scalar != scalar:
        raise ScenarioError(f"{_where(where, 'mean')}: expected the shape of 'sigma'")
    truncate = data.get("truncate")
    if truncate is not None and (
        isinstance(truncate, bool) or not isinstance(truncate, int | float) or truncate < 0.5
    ):
        raise ScenarioError(
            f"{_where(where, 'truncate')}: expected a number of sigmas >= 0.5, got {truncate!r}"
        )
    return Dispersion(
        head.name,
        head.key,
        head.derived,
        head.distribution,
        apply,
        head.drift,
        None if scalar else len(sigma),
        mean=mean,
        sigma=sigma,
        truncate=None if truncate is None else float(truncate),
    )


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value
