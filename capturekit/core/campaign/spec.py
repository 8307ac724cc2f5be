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
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from capturekit.core.campaign.dispersion import (
    Derived,
    Dispersion,
    Distribution,
    Value,
    parse_dispersion,
)
from capturekit.core.config.records import build, param
from capturekit.errors import ScenarioError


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
        ("truth", "images", "vision", "closed_loop"),
        doc="glob patterns of run artifacts deleted once the run is summarized (the bags)",
    )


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
