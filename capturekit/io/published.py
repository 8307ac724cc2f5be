"""The paper's published numbers (``data/paper2010-published.toml``), for comparisons."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import tomllib

from capturekit.errors import ArtifactError
from capturekit.io.resources import PackagedFolder, packaged_file

PUBLISHED = packaged_file(PackagedFolder.DATA, "paper2010-published.toml")


def read_published(path: Path = PUBLISHED) -> dict[str, Any]:
    """The published values as nested dicts (see the file's comments for units)."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ArtifactError(f"{path}: published values not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ArtifactError(f"{path}: malformed TOML: {exc}") from None
