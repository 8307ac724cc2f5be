"""Run manifests: what produced a run folder and checksums of everything in it."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from capturekit.errors import ArtifactError
from capturekit.io.atomic import Staging, atomic_write_bytes

MANIFEST = "manifest.json"
DEPENDENCIES = (
    "capturekit",
    "dartpy",
    "numpy",
    "scipy",
    "pandas",
    "pyarrow",
    "rosbags",
    "click",
    "tomli-w",
    "opencv-python-headless",
    "matplotlib",
    "moderngl",
    "tqdm",
)


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def artifact_checksums(run_dir: Path, names: Iterable[str]) -> dict[str, dict[str, Any]]:
    # run_dir: the run folder, or a staging folder's ``out`` that mirrors it
    """sha256 and size of each artifact; a folder artifact (a bag) lists each file. A
    Parquet table also gets ``content_sha256``, the hash of its deterministic columns
    (``io.parquet.content_sha256``: wall-clock timing columns left out)."""
    from capturekit.io.parquet import content_sha256  # pyarrow: only when a stage records

    out: dict[str, dict[str, Any]] = {}
    for name in names:
        path = run_dir / name
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for f in files:
            entry: dict[str, Any] = {"sha256": sha256_file(f), "bytes": f.stat().st_size}
            if f.suffix == ".parquet":
                entry["content_sha256"] = content_sha256(f)
            out[f.relative_to(run_dir).as_posix()] = entry
    return out


def versions() -> dict[str, str]:
    """Python, platform and the versions of capturekit and its dependencies."""
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for dist in DEPENDENCIES:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def machine() -> str:
    """CPU model and core count, for quoting benchmark figures beside ``versions()``."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores"


def read_manifest(run_dir: Path) -> dict[str, Any]:
    """The run's manifest, or an empty one if the folder has none yet."""
    path = run_dir / MANIFEST
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return {"stages": {}}
    except OSError as exc:
        raise ArtifactError(f"{path}: unreadable manifest ({exc.strerror or exc})") from None
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ArtifactError(f"{path}: manifest is not UTF-8 (byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ArtifactError(
            f"{path}: manifest is not JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    if not isinstance(data, dict):
        raise ArtifactError(f"{path}: expected a JSON object, got {type(data).__name__}")
    stages = data.setdefault("stages", {})
    if not isinstance(stages, dict):
        raise ArtifactError(f"{path}: key stages: expected an object, got {type(stages).__name__}")
    for name, entry in stages.items():
        artifacts = entry.get("artifacts", {}) if isinstance(entry, dict) else None
        if not isinstance(artifacts, dict) or not all(
            isinstance(v, dict) and isinstance(v.get("sha256"), str) for v in artifacts.values()
        ):
            raise ArtifactError(
                f"{path}: key stages.{name}: expected an object with artifacts and their sha256"
            )
    return data


@dataclass(frozen=True)
class StageEntry:
    """One stage's entry for ``record_stages``: its artifacts, wall time and extra fields."""

    stage: str
    artifacts: tuple[str, ...]
    wall_time_s: float
    extra: Mapping[str, Any] | None = None


def record_stage(
    run_dir: Path,
    stage: str,
    *,
    scenario_name: str,
    scenario_sha256: str,
    seed: int,
    wall_time_s: float,
    artifacts: Iterable[str],
    extra: Mapping[str, Any] | None = None,
    staging: Staging | None = None,
) -> dict[str, Any]:
    """Add (or replace) one stage's entry in ``manifest.json``, atomically. With
    ``staging``, the artifacts are the staged ones: they are committed into the run folder
    together with the new manifest (``io.atomic.Staging.commit``)."""
    return record_stages(
        run_dir,
        [StageEntry(stage, tuple(artifacts), wall_time_s, extra)],
        scenario_name=scenario_name,
        scenario_sha256=scenario_sha256,
        seed=seed,
        staging=staging,
    )


def record_stages(
    run_dir: Path,
    entries: Sequence[StageEntry],
    *,
    scenario_name: str,
    scenario_sha256: str,
    seed: int,
    staging: Staging | None = None,
) -> dict[str, Any]:
    """``record_stage`` for several stages at once (``import`` writes the artifacts of
    render, calibrate and simulate): every entry and, with ``staging``, every staged
    artifact committed in one step."""
    manifest = read_manifest(run_dir)
    manifest.update(
        {
            "scenario": scenario_name,
            "scenario_sha256": scenario_sha256,
            "seed": seed,
            "versions": versions(),
        }
    )
    names: list[str] = []
    for e in entries:
        manifest["stages"][e.stage] = {
            "wall_time_s": round(e.wall_time_s, 3),
            "artifacts": artifact_checksums(staging.out if staging else run_dir, e.artifacts),
            **(dict(e.extra) if e.extra else {}),
        }
        names += [n for n in e.artifacts if n not in names]
    text = (json.dumps(manifest, indent=2) + "\n").encode()
    if staging is None:
        atomic_write_bytes(run_dir / MANIFEST, text)
    else:
        staging.commit(names, run_dir / MANIFEST, text)
    return manifest


def update_stage(run_dir: Path, stage: str, fields: Mapping[str, Any]) -> dict[str, Any]:
    """Merge ``fields`` into an already recorded stage's entry, atomically."""
    manifest = read_manifest(run_dir)
    if stage not in manifest["stages"]:
        raise ArtifactError(f"{run_dir / MANIFEST}: no entry for stage {stage!r}")
    manifest["stages"][stage].update(dict(fields))
    atomic_write_bytes(run_dir / MANIFEST, (json.dumps(manifest, indent=2) + "\n").encode())
    return manifest
