"""Feature algorithms: the interface, the context they are built from, and their registry.

A feature algorithm measures one feature of the target (a ``[[target.features]]`` entry of
a kind it declares in ``KINDS``) from a stereo pair: ``measure(left, right, info)`` returns a
``FeatureMeasurement`` (status, the pose of Σ_F in Σ_R1, its covariance, the axes it cannot
observe). It is built once per image sequence from a ``FeatureContext`` and may track from
frame to frame, like the support's algorithms (``vision.interface``).

The registry holds the built-in ones (``ring``, ``nozzle``, ``boom``); users add theirs with
``register_feature_algorithm`` in their code or an entry point of the group
``capturekit.algorithms`` in their package (``vision.plugins``; docs/features.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.camera.feature_measurement import FeatureMeasurement
from capturekit.core.config.features import FeatureConfig
from capturekit.core.config.scenario import Scenario
from capturekit.core.spatial.frames import FloatArray
from capturekit.core.target.features import feature_named
from capturekit.errors import ScenarioError
from capturekit.vision.interface import FrameInfo


@dataclass(frozen=True)
class FeatureContext:
    """What a feature algorithm knows before the first frame: the calibrated pair, the
    image size, the feature's model (its kind's dimensions) and its placement on the bus."""

    calibration: StereoCalibration
    width_px: int
    height_px: int
    feature: FeatureConfig
    T_body_from_feature: FloatArray
    body_size_xyz: tuple[float, ...]
    # The attitude of the target's body in Σ_R1 the mission expects (the approach's desired
    # relative attitude): what tells a symmetric shape's poses apart (``body_contour``).
    R_r1_from_body_prior: FloatArray | None = None


class FeatureAlgorithm(Protocol):
    """One stereo pair in, one feature measurement out; may track state between frames."""

    def measure(
        self, left: np.ndarray, right: np.ndarray, info: FrameInfo | None = None
    ) -> FeatureMeasurement: ...


FeatureAlgorithmFactory = Callable[[FeatureContext], FeatureAlgorithm]
FEATURE_ALGORITHMS: dict[str, FeatureAlgorithmFactory] = {}


def kinds_of(factory: Any) -> tuple[str, ...]:
    """The feature kinds a factory declares it measures (``KINDS``), or ()."""
    kinds = getattr(factory, "KINDS", ())
    if isinstance(kinds, str) or not all(isinstance(k, str) for k in kinds):
        raise TypeError(f"{factory!r}: KINDS must be a tuple of feature kind names")
    return tuple(kinds)


def register_feature_algorithm(
    name: str,
) -> Callable[[FeatureAlgorithmFactory], FeatureAlgorithmFactory]:
    """Class decorator: make a feature algorithm (with ``KINDS``) available as ``name``."""

    def deco(factory: FeatureAlgorithmFactory) -> FeatureAlgorithmFactory:
        if not kinds_of(factory):
            raise TypeError(f"feature algorithm {name!r}: declares no KINDS")
        FEATURE_ALGORITHMS[name] = factory
        return factory

    return deco


def _loaded() -> dict[str, FeatureAlgorithmFactory]:
    from capturekit.vision import plugins  # the built-in ones and the entry points

    plugins.load_algorithm_plugins()
    return FEATURE_ALGORITHMS


def get_feature_algorithm(name: str) -> FeatureAlgorithmFactory:
    """A registered feature algorithm; ScenarioError naming the known ones otherwise."""
    registry = _loaded()
    if name in registry:
        return registry[name]
    raise ScenarioError(
        f"--algorithm {name}: not a feature algorithm (registered: {', '.join(sorted(registry))})"
    )


def algorithms_for(kind: str) -> list[str]:
    """The registered feature algorithms that measure ``kind``."""
    return sorted(n for n, f in _loaded().items() if kind in kinds_of(f))


def feature_context(
    scenario: Scenario, calibration: StereoCalibration, feature_name: str
) -> FeatureContext:
    """The context of the scenario's feature ``feature_name``."""
    tgt = scenario.target
    feature = feature_named(tgt, feature_name)
    cams = scenario.cameras
    return FeatureContext(
        calibration,
        cams.width_px,
        cams.height_px,
        feature,
        feature.T_body_from_feature(tgt.body_size),
        tuple(tgt.body_size),
        expected_body_attitude(scenario),
    )


def expected_body_attitude(scenario: Scenario) -> FloatArray:
    """R_r1_from_body at the approach's desired relative attitude (Σ_R2 in Σ_R1, Eq. 49)."""
    from capturekit.core.spatial.frames import rotation_from_euler_zyx_deg
    from capturekit.core.spatial.geometry import target_support_frames

    R_r1_from_r2 = rotation_from_euler_zyx_deg(scenario.approach.desired_attitude_deg).as_matrix()
    R_body_from_r2 = target_support_frames(scenario.target).T_points_from_r2[:3, :3]
    return np.asarray(R_r1_from_r2 @ R_body_from_r2.T)
