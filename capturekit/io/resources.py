"""Files shipped with the package: the scenarios of ``pipelines/`` and the published values
of ``data/``.

In a checkout they sit in those top-level folders; a wheel carries them as the data
packages ``capturekit.pipelines`` and ``capturekit.data`` (pyproject.toml's package-dir).
"""

from __future__ import annotations

from enum import Enum
from importlib import resources
from pathlib import Path

# capturekit/io/resources.py -> the folder that holds capturekit/ (a checkout's root).
_CHECKOUT = Path(__file__).resolve().parents[2]


class PackagedFolder(Enum):
    """A top-level folder of the checkout that the wheel installs inside the package."""

    PIPELINES = "pipelines"
    DATA = "data"


def packaged_file(folder: PackagedFolder, name: str) -> Path:
    """The path of ``folder/name`` beside the imported capturekit: installed, in the data
    package ``capturekit.<folder>``; in a checkout (or an editable install, whose finder
    maps no folder without ``__init__.py``), in the top-level folder.

    The file need not exist: readers report a missing one with their own error.
    """
    try:
        root = resources.files(f"capturekit.{folder.value}")
    except ModuleNotFoundError:
        return _CHECKOUT / folder.value / name
    # Installed from a wheel the package is a plain folder, so its files are real paths.
    return Path(str(root.joinpath(name)))
