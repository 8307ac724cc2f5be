"""Scenario TOML files: read with overrides, validate, write the resolved scenario."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import tomli_w
import tomllib

from capturekit.core.config.scenario import Scenario, apply_override, scenario_from_dict
from capturekit.errors import ScenarioError
from capturekit.io.atomic import atomic_write_bytes
from capturekit.io.resources import PackagedFolder, packaged_file

PAPER_SCENARIO = "paper2010"


def default_scenario_path() -> Path:
    """The paper's scenario, ``pipelines/paper2010.toml`` (installed: the package's copy)."""
    return packaged_file(PackagedFolder.PIPELINES, f"{PAPER_SCENARIO}.toml")


def parse_override(text: str) -> tuple[str, Any]:
    """``dotted.key=VALUE`` with a TOML-typed value; a bare word is taken as a string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ScenarioError(f'--set {text!r}: expected KEY=VALUE, e.g. orbit.model="none"')
    raw = raw.strip()
    try:
        return key, tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if raw and all(c.isalnum() or c in "_-." for c in raw):
            return key, raw
        raise ScenarioError(f"--set {key}: value {raw!r} is not a TOML value") from None


def read_scenario_dict(path: Path) -> dict[str, Any]:
    """Parse a scenario file; a missing or malformed file is one clear error."""
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: scenario file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read scenario file ({exc})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML: {exc}") from None


def load_scenario(path: Path | None = None, overrides: Sequence[str] = ()) -> Scenario:
    """Load, override and validate a scenario (default: the paper's)."""
    path = path or default_scenario_path()
    data = read_scenario_dict(path)
    overridden: list[str] = []
    for text in overrides:
        key, value = parse_override(text)
        apply_override(data, key, value)
        overridden.append(key)
    try:
        return scenario_from_dict(data)
    except ScenarioError as exc:
        # A value given with --set is the user's, not the file's: name the option.
        message = str(exc)
        failed = message.split(":", 1)[0]
        for key in reversed(overridden):
            if failed == key:
                raise ScenarioError(f"--set {message}") from None
            if failed.startswith((f"{key}.", f"{key}[")):
                raise ScenarioError(f"--set {key}: {message}") from None
        raise ScenarioError(f"{path}: {message}") from None


def write_scenario(path: Path, scenario: Scenario) -> None:
    """Write the resolved scenario (every value, defaults included) as TOML, atomically."""
    text = "# Resolved scenario: the file, its overrides and every default.\n"
    text += tomli_w.dumps(scenario.to_dict())
    atomic_write_bytes(path, text.encode("utf-8"))
