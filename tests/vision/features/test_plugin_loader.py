"""The entry point loader: a feature algorithm (with KINDS) joins the feature registry, any
other algorithm the support's, a broken one is logged and skipped."""

import logging
from importlib.metadata import EntryPoint

import pytest

from capturekit.core.target import kinds
from capturekit.vision import plugins
from capturekit.vision.algorithms import REGISTRY, SubpixelAlgorithm, get_algorithm
from capturekit.vision.features.interface import FEATURE_ALGORITHMS, get_feature_algorithm
from capturekit.vision.features.ring import RingAlgorithm


class TracedSubpixel(SubpixelAlgorithm):
    """A support algorithm from a plugin."""


class SecondRing(RingAlgorithm):
    """A feature algorithm from a plugin."""


def fake_entry_points(group):
    return {
        plugins.ENTRY_POINT_GROUP: [
            EntryPoint("traced_subpixel", f"{__name__}:TracedSubpixel", group),
            EntryPoint("second_ring", f"{__name__}:SecondRing", group),
            EntryPoint("broken", "no_such_module_xyz:Nothing", group),
        ],
        kinds.ENTRY_POINT_GROUP: [EntryPoint("bad_kind", "no_such_module_xyz:Kind", group)],
    }.get(group, [])


def test_entry_points_join_their_registries(monkeypatch, caplog):
    monkeypatch.setattr(plugins, "entry_points", fake_entry_points)
    monkeypatch.setattr(kinds, "entry_points", fake_entry_points)
    try:
        with caplog.at_level(logging.WARNING):
            plugins.load_algorithm_plugins(force=True)
            kinds.load_plugins(force=True)
        assert get_algorithm("traced_subpixel") is TracedSubpixel
        assert get_feature_algorithm("second_ring") is SecondRing
        assert "second_ring" not in REGISTRY and "traced_subpixel" not in FEATURE_ALGORITHMS
        logged = caplog.text
        assert "algorithm plugin broken = no_such_module_xyz:Nothing not loaded" in logged
        assert "feature plugin bad_kind = no_such_module_xyz:Kind not loaded" in logged
        assert "paf_ring" in kinds.kind_names()  # the built-in kinds are still there
    finally:
        REGISTRY.pop("traced_subpixel", None)
        FEATURE_ALGORITHMS.pop("second_ring", None)


def test_a_feature_algorithm_refuses_the_support():
    from capturekit.errors import ScenarioError

    with pytest.raises(ScenarioError, match=r"^--algorithm ring: measures a paf_ring, not the"):
        get_algorithm("ring")
