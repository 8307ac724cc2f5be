"""Monte Carlo campaigns: dispersions as data, per-run parameters, success statistics.

A campaign file (``pipelines/paper2010-campaign.toml``) names a base scenario and a list of
dispersions: distributions over scenario values (``chaser.initial.position``,
``target.mode``, ``noise.variance`` …) or over a few *derived* camera parameters (focal
length and baseline scale factors). Run ``i`` draws its values from its own random streams,
seeded by ``SeedSequence([campaign seed, i, crc32(dispersion name)])``, so any run's
parameters depend only on the campaign seed, the run index and that dispersion's own
settings (adding a dispersion leaves the others' draws unchanged). Each run is expressed
as scenario overrides in the CLI's ``--set KEY=VALUE`` form: the run *is* the base
scenario plus those strings, and can be rerun from them alone.

Camera miscalibration. A dispersion marked ``drift = true`` (the default for the derived
``focal_scale`` and ``baseline_scale``) perturbs the *true* cameras after the chaser was
calibrated: its overrides go to the world the run simulates and renders, and the
calibration the chaser navigates with is made from the scenario without them.

This module is pure numpy (plus scipy's beta quantiles for Clopper–Pearson).
"""

from __future__ import annotations

import enum
import hashlib
import json
import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.config.records import build, param
from capturekit.errors import ScenarioError

Value = float | int | bool | str | tuple[float, ...]
"""A sampled value: a number, a flag, a word, or a vector of numbers."""

SEED_STREAM = 0x5EED
"""Entropy word of a run's scenario-seed stream: SeedSequence([seed, index, SEED_STREAM])."""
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


class CalibrationSource(enum.Enum):
    """Where the calibration the chaser navigates with comes from."""

    NOMINAL = "nominal"  # the exact model of the undrifted cameras (core.camera.calibration)
    STAGE = "stage"  # the calibrate stage on rendered marker boards (undrifted cameras)


class Executor(enum.Enum):
    LOCAL = "local"  # in-process (1 worker) or a pool of spawned processes
    DASK = "dask"  # dask.distributed: a LocalCluster, or a scheduler by address


@dataclass(frozen=True, kw_only=True)
class CampaignMeta:
    name: str = param(doc="short name")
    description: str = param("", doc="free text")
    scenario: str = param(doc="base scenario TOML, relative to the campaign file")
    seed: int = param(0, ge=0, le=2**63 - 1, doc="master seed of every run's draws")
    runs: int = param(100, ge=1, le=1_000_000, doc="default number of runs")
    overrides: tuple[str, ...] = param((), doc="KEY=VALUE applied to every run first")


@dataclass(frozen=True, kw_only=True)
class MissionOptions:
    """How each run flies (the closed loop's options, docs/closed-loop-schema.md)."""

    sensing: str = param("vision", doc="vision (the chaser's cameras) or truth")
    algorithm: str = param("subpixel", doc="registered vision algorithm")
    latency_compensation: bool = param(True)
    planner: str = param("cpc", doc="arm planner")
    chaser_calibration: CalibrationSource = param(CalibrationSource.NOMINAL)


@dataclass(frozen=True, kw_only=True)
class OutputOptions:
    drop: tuple[str, ...] = param(
        ("*.bag",), doc="glob patterns of run artifacts deleted once the run is summarized"
    )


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


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed campaign file."""

    meta: CampaignMeta
    mission: MissionOptions
    output: OutputOptions
    dispersions: tuple[Dispersion, ...]

    def digest(self) -> str:
        """SHA-256 of the campaign's canonical JSON (what defines every run's draws)."""
        text = json.dumps(campaign_to_plain(self), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class RunPlan:
    """Everything that defines run ``index``: its seed, sampled values and overrides."""

    index: int
    seed: int
    values: tuple[tuple[str, Value], ...]  # dispersion name -> sampled value, file order
    overrides: tuple[str, ...]  # the campaign's, the seed, then the non-drift dispersions
    drift_overrides: tuple[str, ...]  # applied to the world only (true cameras)

    @property
    def world_overrides(self) -> tuple[str, ...]:
        """Overrides of the scenario the run simulates and renders."""
        return (*self.overrides, *self.drift_overrides)


# ---- parsing ---------------------------------------------------------------------------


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

    def forbid(*names: str) -> None:
        for n in names:
            if n in data:
                raise ScenarioError(
                    f"{_where(where, n)}: not a parameter of a {dist.value} distribution"
                )

    if dist is Distribution.CHOICE:
        forbid("mean", "sigma", "truncate", "low", "high", "apply")
        if derived is not None:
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
            name, key, None, dist, Apply.VALUE, drift, None, values=tuple(values), weights=weights
        )

    forbid("values", "weights")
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
    if dist is Distribution.UNIFORM:
        forbid("mean", "sigma", "truncate")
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
        return Dispersion(name, key, derived, dist, apply, drift, size, low=low, high=high)

    forbid("low", "high")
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
        name,
        key,
        derived,
        dist,
        apply,
        drift,
        None if scalar else len(sigma),
        mean=mean,
        sigma=sigma,
        truncate=None if truncate is None else float(truncate),
    )


def campaign_from_dict(data: Mapping[str, Any]) -> CampaignSpec:
    """Validate a parsed campaign file; errors name the key and the bad value."""
    unknown = sorted(set(data) - {"campaign", "mission", "output", "dispersions"})
    if unknown:
        raise ScenarioError(
            f"{unknown[0]}: unknown key (known here: campaign, dispersions, mission, output)"
        )
    if "campaign" not in data:
        raise ScenarioError("campaign: missing required key")
    meta = build(CampaignMeta, data["campaign"], "campaign")
    mission = build(MissionOptions, data.get("mission", {}), "mission")
    output = build(OutputOptions, data.get("output", {}), "output")
    raw = data.get("dispersions", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"dispersions: expected an array of tables, got {raw!r}")
    dispersions = tuple(parse_dispersion(d, f"dispersions[{i}]") for i, d in enumerate(raw))
    names: dict[str, int] = {}
    targets: dict[str, int] = {}
    for i, d in enumerate(dispersions):
        if d.name in names:
            raise ScenarioError(
                f"dispersions[{i}].name: {d.name!r} is already the name of dispersions"
                f"[{names[d.name]}]"
            )
        names[d.name] = i
        for t in _touched_keys(d):
            if t in targets:
                raise ScenarioError(
                    f"dispersions[{i}]: {t} is already dispersed by dispersions[{targets[t]}]"
                )
            targets[t] = i
    return CampaignSpec(meta, mission, output, dispersions)


def _touched_keys(d: Dispersion) -> tuple[str, ...]:
    if d.derived is Derived.FOCAL_SCALE:
        return ("cameras.fov_deg",)
    if d.derived is Derived.BASELINE_SCALE:
        return ("cameras.base_left.position", "cameras.base_right.position")
    return (d.key,) if d.key is not None else ()


def campaign_to_plain(spec: CampaignSpec) -> dict[str, Any]:
    """The spec as plain data (JSON-ready; the digest's input)."""
    from capturekit.core.config.records import to_plain

    out: dict[str, Any] = {
        "campaign": to_plain(spec.meta),
        "mission": to_plain(spec.mission),
        "output": to_plain(spec.output),
        "dispersions": [],
    }
    for d in spec.dispersions:
        item: dict[str, Any] = {"name": d.name, "distribution": d.distribution.value}
        if d.distribution is not Distribution.CHOICE:
            item["apply"] = d.apply.value
        item["drift"] = d.drift
        item["key" if d.key is not None else "derived"] = (
            d.key if d.key is not None else d.derived.value  # type: ignore[union-attr]
        )
        for f in ("mean", "sigma", "low", "high", "values", "weights"):
            v = getattr(d, f)
            if v:
                item[f] = list(v) if d.size is not None or f in ("values", "weights") else v[0]
        if d.truncate is not None:
            item["truncate"] = d.truncate
        out["dispersions"].append(item)
    return out


# ---- values in the scenario and as overrides -----------------------------------------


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


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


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


def value_columns(spec: CampaignSpec) -> list[tuple[str, str, str]]:
    """(column, dispersion name, element) of the sampled values: ``param.NAME`` for a
    scalar, ``param.NAME.x`` … (3 elements) or ``param.NAME.1`` … otherwise."""
    out = []
    for d in spec.dispersions:
        if d.size is None:
            out.append((f"param.{d.name}", d.name, ""))
        else:
            names = ("x", "y", "z") if d.size == 3 else tuple(str(i + 1) for i in range(d.size))
            out += [(f"param.{d.name}.{c}", d.name, c) for c in names]
    return out


def flatten_values(spec: CampaignSpec, plan: RunPlan) -> dict[str, Any]:
    """A plan's sampled values as scalar columns (see ``value_columns``)."""
    by_name = dict(plan.values)
    out: dict[str, Any] = {}
    for column, name, element in value_columns(spec):
        v = by_name[name]
        if element:
            idx = ("x", "y", "z").index(element) if element in "xyz" else int(element) - 1
            out[column] = float(v[idx])  # type: ignore[index]
        else:
            out[column] = v
    return out


# ---- events: the per-run summary ------------------------------------------------------


@dataclass(frozen=True)
class EventColumn:
    """One summary column from the events dict: dotted path, Arrow-ish type, unit."""

    name: str
    dtype: str  # float64, int64, bool, str
    unit: str
    description: str


EVENT_COLUMNS: tuple[EventColumn, ...] = (
    EventColumn("schema", "str", "", "events schema (capturekit.events/1)"),
    EventColumn("sensing", "str", "", "vision, or truth for the ground-truth mission"),
    EventColumn("algorithm", "str", "", "vision algorithm"),
    EventColumn("latency_compensation", "bool", "", "latency compensation on"),
    EventColumn("planner", "str", "", "arm planner"),
    EventColumn("reached_desired_pose_s", "float64", "s", "estimate within the thresholds"),
    EventColumn("reached_desired_pose_truth_s", "float64", "s", "truth within the thresholds"),
    EventColumn("capture_started_s", "float64", "s", "arm motion started"),
    EventColumn("captured_s", "float64", "s", "target grasped"),
    EventColumn("success", "bool", "", "the mission's own verdict"),
    EventColumn("failure_reason", "str", "", "why not, when not"),
    EventColumn("min_clearance_m", "float64", "m", "smallest chaser-target clearance"),
    EventColumn("collisions.count", "int64", "1", "contacts reported"),
    EventColumn("propellant_kg", "float64", "kg", "propellant used"),
    *(
        EventColumn(f"tracking.{part}.{name}", "float64", unit, f"tracking error, {part}")
        for part in ("overall", "within_2m")
        for name, unit in (
            ("position_max_m", "m"),
            ("attitude_max_deg", "deg"),
            ("position_rms_m", "m"),
            ("attitude_rms_deg", "deg"),
        )
    ),
    EventColumn("nees.mean", "float64", "1", "mean NEES"),
    EventColumn("nees.lower", "float64", "1", "NEES consistency bound, lower"),
    EventColumn("nees.upper", "float64", "1", "NEES consistency bound, upper"),
    EventColumn("nees.dof", "int64", "1", "NEES degrees of freedom"),
    EventColumn("measurements.frames", "int64", "1", "vision frames"),
    EventColumn("measurements.ok", "int64", "1", "frames with a pose"),
    EventColumn("measurements.accepted", "int64", "1", "poses fused"),
    *(
        EventColumn(
            f"measurement_error.{name}", "float64", unit, "vision pose − truth at image time"
        )
        for name, unit in (
            ("count", "1"),
            ("position_rms_m", "m"),
            ("position_max_m", "m"),
            ("attitude_rms_deg", "deg"),
            ("attitude_max_deg", "deg"),
        )
    ),
    EventColumn("wall_time_s", "float64", "s", "the mission's own wall time"),
    EventColumn("realtime_factor", "float64", "1", "simulated s per wall s"),
)
"""The summary's event columns, a fixed schema (null where a run has no value)."""

VOLATILE_EVENTS = frozenset({"wall_time_s", "realtime_factor"})
"""Event keys that measure the machine, not the mission: left out of comparisons."""


def _lookup(events: Mapping[str, Any], path: str) -> Any:
    node: Any = events
    for part in path.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _cast(value: Any, dtype: str) -> Any:
    if value is None:
        return None
    if dtype == "float64":
        if isinstance(value, bool) or not isinstance(value, int | float):
            return None
        return float(value)
    if dtype == "int64":
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            return None
        return int(value)
    if dtype == "bool":
        return bool(value) if isinstance(value, bool | np.bool_) else None
    return str(value)


def flatten_events(events: Mapping[str, Any]) -> dict[str, Any]:
    """The events dict onto ``EVENT_COLUMNS`` (None where absent or not of the type);
    ``collisions.count`` from the list's length."""
    out = {c.name: _cast(_lookup(events, c.name), c.dtype) for c in EVENT_COLUMNS}
    collisions = events.get("collisions")
    if isinstance(collisions, list):
        out["collisions.count"] = len(collisions)
    return out


def comparable_events(events: Mapping[str, Any]) -> dict[str, Any]:
    """The events without the machine-dependent keys, for run-to-run comparisons."""
    return {k: v for k, v in events.items() if k not in VOLATILE_EVENTS}


# ---- the ground-truth mission's events -----------------------------------------------


def rotation_angle_deg(quat_wxyz: np.ndarray, reference_wxyz: np.ndarray) -> np.ndarray:
    """Angle (deg) of the rotation between unit quaternions (n, 4) and one reference."""
    q = np.asarray(quat_wxyz, float)
    r = np.asarray(reference_wxyz, float)
    dot = np.clip(np.abs(q @ r), 0.0, 1.0)
    return np.degrees(2.0 * np.arccos(dot))


def first_within(
    time_s: np.ndarray,
    position_xyz: np.ndarray,
    quat_wxyz: np.ndarray,
    desired_position: ArrayLike,
    desired_quat_wxyz: ArrayLike,
    position_threshold: float,
    attitude_threshold_deg: float,
) -> tuple[float | None, float, float]:
    """First time the pose is within both thresholds of the desired one (None if never),
    and the smallest position and attitude errors over the run."""
    dp = np.linalg.norm(np.asarray(position_xyz, float) - np.asarray(desired_position), axis=1)
    da = rotation_angle_deg(quat_wxyz, np.asarray(desired_quat_wxyz, float))
    inside = np.flatnonzero((dp <= position_threshold) & (da <= attitude_threshold_deg))
    t = float(np.asarray(time_s)[inside[0]]) if inside.size else None
    return t, float(dp.min()), float(da.min())


# ---- measurement error from the closed-loop table ----------------------------------


def measurement_errors(
    time_s: np.ndarray,
    truth_position_xyz: np.ndarray,
    truth_quat_wxyz: np.ndarray,
    meas_time_s: np.ndarray,
    meas_position_xyz: np.ndarray,
    meas_quat_wxyz: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and attitude (deg) errors of each measurement against the truth at its
    image time: the truth is interpolated between the GNC steps that bracket the image
    time (linearly for the position, by slerp for the attitude). Rows without a
    measurement (NaN time or position) or with an image time outside the table are
    skipped."""
    t = np.asarray(time_s, float)
    tm = np.asarray(meas_time_s, float)
    pm = np.asarray(meas_position_xyz, float)
    qm = np.asarray(meas_quat_wxyz, float)
    keep = np.isfinite(tm) & np.all(np.isfinite(pm), axis=1) & np.all(np.isfinite(qm), axis=1)
    keep &= (tm >= t[0]) & (tm <= t[-1])
    tm, pm, qm = tm[keep], pm[keep], qm[keep]
    if tm.size == 0 or t.size < 2:
        return np.zeros(0), np.zeros(0)
    p = np.asarray(truth_position_xyz, float)
    q = np.asarray(truth_quat_wxyz, float)
    p_true = np.column_stack([np.interp(tm, t, p[:, j]) for j in range(3)])
    k = np.clip(np.searchsorted(t, tm, side="right") - 1, 0, len(t) - 2)
    span = t[k + 1] - t[k]
    s = np.where(span > 0, (tm - t[k]) / np.where(span > 0, span, 1.0), 0.0)
    q_true = _slerp(q[k], q[k + 1], s)
    dpos = np.linalg.norm(pm - p_true, axis=1)
    dot = np.clip(np.abs(np.sum(qm * q_true, axis=1)), 0.0, 1.0)
    return dpos, np.degrees(2.0 * np.arccos(dot))


def _slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    q0 = np.atleast_2d(q0)
    q1 = np.atleast_2d(q1).copy()
    dot = np.sum(q0 * q1, axis=1)
    q1[dot < 0] *= -1.0
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-9
    sin = np.where(small, 1.0, np.sin(theta))
    a = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / sin)
    b = np.where(small, s, np.sin(s * theta) / sin)
    out = a[:, None] * q0 + b[:, None] * q1
    return np.asarray(out / np.linalg.norm(out, axis=1, keepdims=True))


def error_summary(position_m: np.ndarray, attitude_deg: np.ndarray) -> dict[str, float]:
    """``measurement_error.*`` figures: count, RMS and max of each (NaN with none)."""
    n = int(np.asarray(position_m).size)
    if n == 0:
        nan = float("nan")
        return {
            "count": 0.0,
            "position_rms_m": nan,
            "position_max_m": nan,
            "attitude_rms_deg": nan,
            "attitude_max_deg": nan,
        }
    p, a = np.asarray(position_m, float), np.asarray(attitude_deg, float)
    return {
        "count": float(n),
        "position_rms_m": float(np.sqrt(np.mean(p**2))),
        "position_max_m": float(p.max()),
        "attitude_rms_deg": float(np.sqrt(np.mean(a**2))),
        "attitude_max_deg": float(a.max()),
    }


# ---- statistics ----------------------------------------------------------------------


@dataclass(frozen=True)
class Proportion:
    """k successes of n with a two-sided confidence interval."""

    successes: int
    trials: int
    low: float
    high: float
    confidence: float
    method: str

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else float("nan")


def _z(confidence: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(0.5 + confidence / 2.0))


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> Proportion:
    """Wilson's score interval: good coverage at every n and p, never outside [0, 1]."""
    if not 0 <= successes <= trials:
        raise ValueError(f"expected 0 <= successes <= trials, got {successes} of {trials}")
    if trials == 0:
        return Proportion(0, 0, 0.0, 1.0, confidence, "wilson")
    z = _z(confidence)
    n, p = float(trials), successes / trials
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2.0 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n))
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return Proportion(successes, trials, low, high, confidence, "wilson")


def clopper_pearson_interval(successes: int, trials: int, confidence: float = 0.95) -> Proportion:
    """The exact (conservative) binomial interval from beta quantiles."""
    from scipy.stats import beta

    if not 0 <= successes <= trials:
        raise ValueError(f"expected 0 <= successes <= trials, got {successes} of {trials}")
    if trials == 0:
        return Proportion(0, 0, 0.0, 1.0, confidence, "clopper-pearson")
    a = 1.0 - confidence
    k, n = successes, trials
    low = 0.0 if k == 0 else float(beta.ppf(a / 2.0, k, n - k + 1))
    high = 1.0 if k == n else float(beta.ppf(1.0 - a / 2.0, k + 1, n - k))
    return Proportion(k, n, low, high, confidence, "clopper-pearson")


def rss_slope_mb_per_run(run_order: Sequence[float], rss_mb: Sequence[float]) -> float:
    """Least-squares slope of a worker's RSS over its runs (MB per run)."""
    x, y = np.asarray(run_order, float), np.asarray(rss_mb, float)
    if x.size < 2 or np.ptp(x) == 0:
        return float("nan")
    return float(np.polyfit(x, y, 1)[0])
