"""The campaign summary's columns: the sampled values and the mission's events."""

from __future__ import annotations

from typing import Any

from capturekit.core.campaign.spec import CampaignSpec, RunPlan
from capturekit.core.mission.events import SummaryField, summary_fields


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


EVENT_COLUMNS: tuple[SummaryField, ...] = summary_fields()
"""The summary's event columns, derived from ``core.mission.events.MissionEvents``'s
fields (null where a run has no value)."""
