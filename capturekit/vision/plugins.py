"""Algorithms from other packages: the entry point group ``capturekit.algorithms``.

A package declares, in its ``pyproject.toml``::

    [project.entry-points."capturekit.algorithms"]
    my_ring = "my_package.module:MyRingAlgorithm"

and capturekit finds it when it first looks an algorithm up, without any edit of
capturekit. An object with a ``KINDS`` attribute (the feature kinds it measures) joins the
feature algorithms (``vision.features.interface``); any other is a support algorithm (a
factory of a ``VisionContext``, ``vision.algorithms``). A plugin that fails to load is
logged and skipped. Feature kinds come through ``capturekit.features``
(``core.target.kinds``). docs/features.md.
"""

from __future__ import annotations

import importlib
import logging
from importlib.metadata import entry_points

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "capturekit.algorithms"
BUILTIN_FEATURE_MODULES = (
    "capturekit.vision.features.ring",
    "capturekit.vision.features.nozzle",
    "capturekit.vision.features.boom",
    "capturekit.vision.features.contour",
)

_loaded = {"builtins": False, "plugins": False}


def load_algorithm_plugins(force: bool = False) -> None:
    """Register the built-in feature algorithms and every ``capturekit.algorithms`` entry
    point (once; ``force`` reads the entry points again)."""
    from capturekit.vision.algorithms import REGISTRY
    from capturekit.vision.features.interface import FEATURE_ALGORITHMS, kinds_of

    if not _loaded["builtins"]:
        _loaded["builtins"] = True
        for module in BUILTIN_FEATURE_MODULES:
            importlib.import_module(module)
    if _loaded["plugins"] and not force:
        return
    _loaded["plugins"] = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            factory = ep.load()
            registry = FEATURE_ALGORITHMS if kinds_of(factory) else REGISTRY
        except Exception as exc:  # a broken plugin is named, never fatal to the others
            log.warning("algorithm plugin %s = %s not loaded: %s", ep.name, ep.value, exc)
            continue
        registry[ep.name] = factory


def feature_algorithm_refusal(name: str) -> None:
    """ScenarioError for a feature algorithm asked to measure the triangular support."""
    from capturekit.errors import ScenarioError
    from capturekit.vision.features.interface import FEATURE_ALGORITHMS, kinds_of

    factory = FEATURE_ALGORITHMS.get(name)
    if factory is not None:
        kinds = ", ".join(kinds_of(factory))
        raise ScenarioError(
            f"--algorithm {name}: measures a {kinds}, not the triangular support "
            f"(capturekit bench features --algorithm {name})"
        )
