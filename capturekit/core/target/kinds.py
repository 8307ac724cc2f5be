"""The open registry of target feature kinds, and the contract a kind implements.

A feature kind (the triangular support, a PAF ring, a nozzle, a boom, the body contour, or
a user's own) is one object, an instance of a ``FeatureKind`` subclass: its name (the
``kind`` key of a ``[[target.features]]`` entry), the frozen dataclass its ``dimensions``
table is built into, its default material, and its geometry: the mesh the renderer draws,
the solids DART collides, and its capture frame Σ_Cap. Every geometric answer is given in
the feature's own frame Σ_F; ``core.target.features`` places it on the bus.

The built-in kinds live in ``core.target.features`` and are registered on first use; users
add theirs with ``register_kind`` in their code or through the entry point group
``capturekit.features`` of their package (``docs/features.md``), without editing capturekit.
"""

from __future__ import annotations

import importlib
import logging
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any, ClassVar

from capturekit.errors import ScenarioError

if TYPE_CHECKING:
    from capturekit.core.config.features import FeatureConfig
    from capturekit.core.spatial.frames import FloatArray
    from capturekit.core.spatial.geometry import Solid
    from capturekit.core.spatial.mesh import Mesh

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "capturekit.features"


class FeatureKind:
    """Base class of a feature kind; subclasses set the class attributes and override the
    geometry they have (the defaults: no mesh, no solids, no capture frame)."""

    name: ClassVar[str] = ""
    dimensions: ClassVar[type] = object  # a frozen dataclass (core.config.records.build)
    material: ClassVar[str] = "support"  # "bus", "panel" or "support" (render.albedo)
    graspable: ClassVar[bool] = False  # has a capture frame the arm may grasp or probe
    capture_override: ClassVar[bool] = True  # [target.features.capture] may replace Σ_Cap

    def validate(self, feature: FeatureConfig, key: str) -> None:
        """Raise ``ScenarioError`` naming ``key``'s sub-key for an inconsistent feature
        (checked when the scenario is read; the dimensions' own bounds come first)."""

    def extent_m(self, feature: FeatureConfig) -> float:
        """Radius of the feature's footprint in its x-y plane (a face mount must fit)."""
        return 0.0

    def mesh(self, feature: FeatureConfig, material: int) -> Mesh | None:
        """Triangles to draw, in Σ_F, every vertex with ``material``."""
        return None

    def solids(self, feature: FeatureConfig) -> list[Solid]:
        """Boxes and cylinders for DART's collisions, in Σ_F."""
        return []

    def capture_frame(self, feature: FeatureConfig) -> FloatArray | None:
        """``T_feature_from_cap`` of the kind's default Σ_Cap (None: nothing to grasp)."""
        return None


_KINDS: dict[str, FeatureKind] = {}
_loaded = {"builtins": False, "plugins": False}


def register_kind(kind: FeatureKind | type[FeatureKind]) -> FeatureKind:
    """Add a kind (an instance, or a class built without arguments) to the registry; a
    second kind of the same name replaces the first. Returns the instance."""
    obj = kind() if isinstance(kind, type) else kind
    if not isinstance(obj, FeatureKind):
        raise TypeError(f"{kind!r} is not a FeatureKind")
    if not obj.name or not obj.name.replace("_", "").isalnum():
        raise ValueError(f"feature kind name {obj.name!r}: expected a word such as paf_ring")
    _KINDS[obj.name] = obj
    return obj


def _load_entry_point(ep: Any) -> None:
    try:
        register_kind(ep.load())
    except Exception as exc:  # a broken plugin is named, never fatal to the others
        log.warning("feature plugin %s = %s not loaded: %s", ep.name, ep.value, exc)


def load_plugins(force: bool = False) -> None:
    """Register the built-in kinds and every ``capturekit.features`` entry point (once;
    ``force`` reads the entry points again, e.g. after installing a package)."""
    if not _loaded["builtins"]:
        _loaded["builtins"] = True
        importlib.import_module("capturekit.core.target.features")
    if force or not _loaded["plugins"]:
        _loaded["plugins"] = True
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            _load_entry_point(ep)


def kind_names() -> list[str]:
    load_plugins()
    return sorted(_KINDS)


def feature_kind(name: str, key: str = "kind") -> FeatureKind:
    """The registered kind ``name``; a ScenarioError naming ``key`` for any other."""
    load_plugins()
    if isinstance(name, str) and name in _KINDS:
        return _KINDS[name]
    raise ScenarioError(f"{key}: expected one of {kind_names()}, got {name!r}")
