import copy

import pytest
import tomllib

from capturekit.core.config.scenario import (
    OrbitModel,
    TargetMode,
    apply_override,
    inertia_matrix,
    scenario_from_dict,
)
from capturekit.errors import ScenarioError


@pytest.fixture(scope="module")
def raw(paper_path):
    return tomllib.loads(paper_path.read_text())


def test_paper_values(paper):
    assert paper.chaser.initial.position == (-5.5, 0.15, -0.3)
    assert paper.chaser.arm.initial_joint_angles_deg == (0.0, -36.0, 39.0, 180.0, -131.0, 133.0)
    assert paper.target.mode is TargetMode.THREE_AXIS
    assert paper.orbit.model is OrbitModel.CW
    assert [link.mass for link in paper.chaser.arm.links] == [20.1, 17.5, 20.1, 17.0, 20.1, 11.9]
    assert paper.approach.desired_position == (1.6, 0.0, 0.0)
    assert paper.orbit.mean_motion_rad_s == pytest.approx(7.2921e-5, rel=1e-3)


def test_round_trip_through_plain_dict(paper):
    again = scenario_from_dict(paper.to_dict())
    assert again == paper
    assert again.digest() == paper.digest()


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("orbit.altitude_km", -5.0, "orbit.altitude_km: expected a value > 100.0, got -5.0"),
        ("orbit.model", "kepler", "orbit.model: expected one of ['cw', 'none'], got 'kepler'"),
        ("chaser.initial.position", [1.0, 2.0], "chaser.initial.position: expected 3 numbers"),
        ("chaser.initial.position", "far", "chaser.initial.position: expected 3 numbers"),
        ("simulation.control_rate_hz", "fast", "simulation.control_rate_hz: expected a number"),
        ("simulation.physics_substeps", 1.5, "simulation.physics_substeps: expected an integer"),
        ("scenario.seed", True, "scenario.seed: expected an integer"),
        ("target.mass", float("nan"), "target.mass: expected a finite number"),
        ("orbit.colour", "blue", "orbit.colour: unknown key"),
        ("chaser.base.moments", [1.0, 1.0, -3.0], "chaser.base.moments: expected a value > 0.0"),
        ("target.spin.axis", [0.0, 0.0, 0.0], "target.spin.axis: expected a non-zero vector"),
    ],
)
def test_bad_values_name_key_and_value(raw, key, value, message):
    data = copy.deepcopy(raw)
    apply_override(data, key, value)
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    assert str(info.value).startswith(message)
    assert "\n" not in str(info.value)


def test_missing_key(raw):
    data = copy.deepcopy(raw)
    del data["chaser"]["base"]["mass"]
    with pytest.raises(ScenarioError, match=r"^chaser\.base\.mass: missing required key$"):
        scenario_from_dict(data)


def test_list_entry_errors_are_indexed(raw):
    data = copy.deepcopy(raw)
    apply_override(data, "chaser.arm.links[3].mass", -1.0)
    with pytest.raises(
        ScenarioError, match=r"^chaser\.arm\.links\[3\]\.mass: expected a value > 0"
    ):
        scenario_from_dict(data)


def test_link_count_is_checked(raw):
    data = copy.deepcopy(raw)
    data["chaser"]["arm"]["links"] = data["chaser"]["arm"]["links"][:5]
    with pytest.raises(ScenarioError, match=r"^chaser\.arm\.links: expected 6 entries"):
        scenario_from_dict(data)


def test_non_positive_definite_inertia(raw):
    data = copy.deepcopy(raw)
    apply_override(data, "chaser.base.products", [600.0, 0.0, 0.0])
    with pytest.raises(ScenarioError, match="not positive definite"):
        scenario_from_dict(data)


def test_override_paths():
    data = {"a": {"b": 1}, "l": [{"x": 1}, {"x": 2}]}
    apply_override(data, "a.b", 5)
    apply_override(data, "a.c.d", [1, 2])
    apply_override(data, "l[1].x", 9)
    assert data == {"a": {"b": 5, "c": {"d": [1, 2]}}, "l": [{"x": 1}, {"x": 9}]}
    with pytest.raises(ScenarioError, match="no entry"):
        apply_override(data, "l[5].x", 1)
    with pytest.raises(ScenarioError, match="is a value"):
        apply_override(data, "a.b.c", 1)


def test_inertia_matrix_is_symmetric_tensor():
    I = inertia_matrix((490, 520, 510), (-1.341, 1.68, -1.55))
    assert I[0, 1] == I[1, 0] == -1.341
    assert I[0, 2] == 1.68 and I[1, 2] == -1.55
