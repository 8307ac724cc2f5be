"""Campaign files and tables: the campaign TOML, the plan and the per-run summary parts.

A campaign folder ``DIR`` holds

- ``campaign.json`` — what it is (names, digests, mission options), ``campaign.toml`` and
  ``base_scenario.toml`` — byte copies of the files it was made from;
- ``plan.parquet`` — one row per planned run: index, seed, its scenario overrides
  (``--set`` strings) and its sampled values (schema ``capturekit.campaign_plan/1``);
- ``summary/part-NNNNN.summary.parquet`` — one row per finished run (schema
  ``capturekit.campaign_summary/2``), written atomically: a run is finished when its part
  exists. ``pandas.read_parquet(DIR / "summary")`` or ``pyarrow.dataset`` read them as one
  table; every part of a campaign has the same schema.

Columns carry ``unit`` and ``description`` metadata, as in ``io.parquet``.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa
import pyarrow.parquet as pq
import tomllib

from capturekit.core.campaign.columns import EVENT_COLUMNS, flatten_values, value_columns
from capturekit.core.campaign.dispersion import Distribution
from capturekit.core.campaign.plan import toml_value
from capturekit.core.campaign.spec import CampaignSpec, RunPlan, campaign_from_dict
from capturekit.errors import ArtifactError, ScenarioError
from capturekit.io import catalog
from capturekit.io.atomic import atomic_path
from capturekit.io.resources import PackagedFolder, packaged_file

if TYPE_CHECKING:
    import pandas as pd

PLAN_SCHEMA = "capturekit.campaign_plan/1"
SUMMARY_SCHEMA = "capturekit.campaign_summary/2"  # /2: event columns of events/2
SUMMARY_DIR = catalog.SUMMARY_DIR.path
CAMPAIGN_JSON = catalog.CAMPAIGN_JSON.path
CAMPAIGN_TOML = catalog.CAMPAIGN_TOML.path
BASE_SCENARIO = catalog.BASE_SCENARIO_TOML.path
RERUNS_DIR = catalog.RERUNS_DIR.path
PART_RE = re.compile(r"^part-(\d+)\.summary\.parquet$")

_TYPES = {
    "float64": pa.float64(),
    "int64": pa.int64(),
    "bool": pa.bool_(),
    "str": pa.string(),
    "list<str>": pa.list_(pa.string()),
}

# (name, dtype, unit, description) of the columns every summary row has, before the
# sampled values and the events.
RUN_COLUMNS: tuple[tuple[str, str, str, str], ...] = (
    ("run_index", "int64", "1", "run number in the campaign, from 0"),
    ("seed", "int64", "1", "the run's scenario seed (scenario.seed)"),
    ("status", "str", "", "ok: the mission ran to its end; error: it raised (see error_*)"),
    ("error_type", "str", "", "exception class of a run that raised"),
    ("error_message", "str", "", "its message"),
    ("error_traceback", "str", "", "its traceback"),
    ("run_wall_time_s", "float64", "s", "wall time of the run in its worker"),
    ("worker", "str", "", "host:pid of the process that ran it"),
    ("worker_pid", "int64", "1", "pid of that process"),
    ("worker_run_number", "int64", "1", "runs that process had done, this one included"),
    ("worker_rss_mb", "float64", "MB", "resident memory of that process after the run"),
    ("run_dir", "str", "", "the run's folder, relative to the campaign folder"),
    ("series_sha256", "str", "", "digest of the run's Parquet time series (values only)"),
    ("overrides", "list<str>", "", "--set strings of the run (world and chaser)"),
    ("drift_overrides", "list<str>", "", "--set strings applied to the world only"),
)


def read_campaign(path: Path) -> tuple[CampaignSpec, Path]:
    """Parse and validate a campaign file; also the base scenario's path (resolved
    against the campaign file's folder)."""
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: campaign file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read campaign file ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML: {exc}") from None
    try:
        spec = campaign_from_dict(data)
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    base = Path(spec.meta.scenario)
    if not base.is_absolute():
        base = path.resolve().parent / base
    return spec, base


def value_dtypes(spec: CampaignSpec) -> dict[str, str]:
    """Column type of each sampled value: float64 for numeric draws; for a choice, the
    values' common type (str, bool, float64), else str (TOML literals)."""
    out: dict[str, str] = {}
    by_name = {d.name: d for d in spec.dispersions}
    for column, name, _ in value_columns(spec):
        d = by_name[name]
        if d.distribution is not Distribution.CHOICE:
            out[column] = "float64"
            continue
        vals = d.values
        if all(isinstance(v, bool) for v in vals):
            out[column] = "bool"
        elif all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
            out[column] = "float64"
        else:
            out[column] = "str"
    return out


def _field(name: str, dtype: str, unit: str, description: str) -> pa.Field:
    return pa.field(name, _TYPES[dtype], metadata={"unit": unit, "description": description})


def summary_columns(spec: CampaignSpec) -> list[tuple[str, str, str, str]]:
    """(name, dtype, unit, description) of every summary column, in order."""
    params = [(c, t, "", "sampled value (see plan.parquet)") for c, t in value_dtypes(spec).items()]
    events = [(c.name, c.dtype, c.unit, c.description) for c in EVENT_COLUMNS]
    extra = [("events_json", "str", "", "the run's whole events.json (JSON)")]
    return [*RUN_COLUMNS, *params, *events, *extra]


def _schema(
    columns: Sequence[tuple[str, str, str, str]], name: str, meta: Mapping[str, Any]
) -> pa.Schema:
    return pa.schema(
        [_field(*c) for c in columns],
        metadata={"capturekit.schema": name, "capturekit.meta": json.dumps(dict(meta))},
    )


def _coerce(value: Any, dtype: str) -> Any:
    """A row value for an Arrow column of ``dtype`` (None stays null)."""
    if value is None:
        return None
    if dtype == "str" and not isinstance(value, str):
        return toml_value(value)
    if dtype == "float64":
        return float(value)
    if dtype == "int64":
        return int(value)
    if dtype == "list<str>":
        return [str(v) for v in value]
    return value


def write_rows(
    path: Path,
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[tuple[str, str, str, str]],
    schema_name: str,
    meta: Mapping[str, Any] | None = None,
) -> None:
    """Rows (dicts) as one Parquet file of a fixed schema, atomically and fsynced (zstd)."""
    schema = _schema(columns, schema_name, meta or {})
    arrays = [
        pa.array([_coerce(r.get(name), dtype) for r in rows], type=_TYPES[dtype])
        for name, dtype, _, _ in columns
    ]
    table = pa.Table.from_arrays(arrays, schema=schema)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
        with open(tmp, "rb") as fh:  # on disk before the rename makes it count
            os.fsync(fh.fileno())


def _read(path: Path, schema_name: str) -> pa.Table:
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found") from None
    except (OSError, pa.ArrowException) as exc:
        raise ArtifactError(f"{path}: not a readable Parquet file ({exc})") from None
    found = (table.schema.metadata or {}).get(b"capturekit.schema", b"").decode()
    if found != schema_name:
        raise ArtifactError(f"{path}: expected a {schema_name} table, found {found or 'none'!r}")
    return table


# ---- the plan -----------------------------------------------------------------------


def plan_columns(spec: CampaignSpec) -> list[tuple[str, str, str, str]]:
    params = [(c, t, "", "sampled value") for c, t in value_dtypes(spec).items()]
    return [
        ("run_index", "int64", "1", "run number, from 0"),
        ("seed", "int64", "1", "the run's scenario seed"),
        ("overrides", "list<str>", "", "--set strings of the run (world and chaser)"),
        ("drift_overrides", "list<str>", "", "--set strings applied to the world only"),
        *params,
    ]


def plan_row(spec: CampaignSpec, plan: RunPlan) -> dict[str, Any]:
    return {
        "run_index": plan.index,
        "seed": plan.seed,
        "overrides": list(plan.overrides),
        "drift_overrides": list(plan.drift_overrides),
        **flatten_values(spec, plan),
    }


def write_plan(path: Path, spec: CampaignSpec, plans: Sequence[RunPlan], digest: str) -> None:
    rows = [plan_row(spec, p) for p in plans]
    write_rows(path, rows, plan_columns(spec), PLAN_SCHEMA, {"campaign_digest": digest})


def read_plan(path: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Plan rows (plain dicts) and the plan's metadata."""
    table = _read(path, PLAN_SCHEMA)
    meta = json.loads((table.schema.metadata or {}).get(b"capturekit.meta", b"{}").decode())
    return table.to_pylist(), meta


# ---- the summary ----------------------------------------------------------------------


def part_path(out_dir: Path, index: int) -> Path:
    return out_dir / SUMMARY_DIR / f"part-{index:05d}.summary.parquet"


def write_summary_row(
    path: Path, row: Mapping[str, Any], columns: Sequence[tuple[str, str, str, str]], digest: str
) -> None:
    """One run's summary part (atomically: it exists whole or not at all)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_rows(path, [row], columns, SUMMARY_SCHEMA, {"campaign_digest": digest})


def read_summary_row(path: Path) -> dict[str, Any]:
    rows = _read(path, SUMMARY_SCHEMA).to_pylist()
    if len(rows) != 1:
        raise ArtifactError(f"{path}: expected one row, found {len(rows)}")
    return dict(rows[0])


def finished_runs(out_dir: Path) -> dict[int, Path]:
    """Run index → summary part, of every run with a part."""
    folder = out_dir / SUMMARY_DIR
    if not folder.is_dir():
        return {}
    out = {}
    for p in folder.iterdir():
        m = PART_RE.match(p.name)
        if m:
            out[int(m.group(1))] = p
    return out


def read_summary(out_dir: Path) -> pd.DataFrame:
    """Every summary part as one DataFrame, sorted by run index."""
    parts = finished_runs(out_dir)
    if not parts:
        raise ArtifactError(f"{out_dir / SUMMARY_DIR}: no summary parts (no finished run)")
    tables = [_read(parts[i], SUMMARY_SCHEMA) for i in sorted(parts)]
    try:
        table = pa.concat_tables(tables, promote_options="default")
    except pa.ArrowInvalid as exc:
        raise ArtifactError(
            f"{out_dir / SUMMARY_DIR}: parts of different schemas ({exc})"
        ) from None
    frame: pd.DataFrame = table.to_pandas()
    return frame.sort_values("run_index").reset_index(drop=True)


# ---- per-run time series ---------------------------------------------------------------


def series_digest(run_dir: Path) -> str:
    """SHA-256 over the values of every Parquet table in a run folder (names, column
    names and values, file metadata excluded): equal digests mean equal time series."""
    import hashlib

    import numpy as np

    h = hashlib.sha256()
    for path in sorted(run_dir.glob("*.parquet")):
        table = pq.read_table(path)
        h.update(path.name.encode() + b"\0")
        for name, column in zip(table.column_names, table.columns, strict=True):
            h.update(name.encode() + b"\0")
            values = column.to_numpy(zero_copy_only=False)
            if values.dtype.kind in "fiub":
                h.update(np.ascontiguousarray(values).tobytes())
            else:
                h.update("\0".join(map(str, values.tolist())).encode())
    return h.hexdigest()


def read_columns(path: Path, names: Sequence[str]) -> dict[str, Any]:
    """Named columns of a Parquet table as numpy arrays (an ArtifactError if missing)."""
    try:
        table = pq.read_table(path, columns=list(names))
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found") from None
    except (OSError, KeyError, pa.ArrowException) as exc:
        raise ArtifactError(f"{path}: cannot read columns {list(names)[:3]}… ({exc})") from None
    return {n: table.column(n).to_numpy(zero_copy_only=False) for n in names}


PAPER_CAMPAIGN = "paper2010-campaign"


def default_campaign_path() -> Path:
    """The paper's campaign, ``pipelines/paper2010-campaign.toml`` (installed: the package's
    copy, beside the scenario its ``scenario`` key names)."""
    return packaged_file(PackagedFolder.PIPELINES, f"{PAPER_CAMPAIGN}.toml")
