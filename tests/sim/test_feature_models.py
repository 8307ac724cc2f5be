"""DART collides with the target's features: the PAF ring's lip, the nozzle's wall, the boom."""

import numpy as np
import pytest

from capturekit.core.spatial.frames import transform
from capturekit.io.scenario_file import load_scenario
from tests.conftest import REPO

dart = pytest.importorskip("dartpy")

from capturekit.sim.contacts import ContactMonitor  # noqa: E402
from capturekit.sim.models import build_models, free_joint_positions  # noqa: E402


def scenario(name):
    return load_scenario(REPO / "pipelines" / f"{name}.toml")


def clearance(sc, base_position):
    models = build_models(sc)
    theta0 = np.radians(sc.chaser.arm.initial_joint_angles_deg)
    T_base = transform(np.eye(3), base_position)
    models.chaser.setPositions(np.concatenate([free_joint_positions(T_base), theta0]))
    models.target.setPositions(free_joint_positions(np.eye(4)))
    return models, ContactMonitor(models).query_clearance(0.0)


def test_the_ring_lip_is_the_nearest_shape_to_a_chaser_facing_it():
    sc = scenario("paf-ring")
    for gap in (0.3, 0.02):
        # The 1.5 m base face to face with the −x face, its centre on the ring's axis: the
        # lip (60 mm proud of the face) is nearer than the bus.
        _models, s = clearance(sc, [-(0.75 + 1.0 + 0.06 + gap), 0.0, 0.0])
        assert s.distance_m == pytest.approx(gap, abs=1e-6)
        assert s.chaser_shape == "base" and s.target_shape.startswith("paf_lip_")


def test_the_nozzle_and_the_boom_collide():
    noz = scenario("nozzle")
    _models, s = clearance(noz, [-(0.75 + 0.8 + 0.5 + 0.1), 0.0, 0.0])
    assert s.target_shape.startswith("apogee_nozzle_stave_")
    assert s.distance_m == pytest.approx(0.1, abs=2e-3)  # the exit rim, 8 mm thick
    boom = scenario("boom")
    # The base beside the boom, its top 0.2 m below the bus: the rod is 50 mm from its face.
    models, s = clearance(boom, [-(0.75 + 0.55 + 0.015 + 0.05), 0.0, -1.65])
    assert s.target_shape == "antenna_boom_rod"
    assert s.distance_m == pytest.approx(0.05, abs=1e-6)
    names = {
        models.target_body.getShapeNode(i).getName()
        for i in range(models.target_body.getNumShapeNodes())
    }
    assert {"bus", "panel", "bar_right", "antenna_boom_rod"} <= names
