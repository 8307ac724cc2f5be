"""The target's features as data: the list form, the older [target.support] form, and the
errors that name the dotted key and the bad value."""

import copy

import numpy as np
import pytest
import tomllib

from capturekit.core.config.features import Face, T_body_from_face
from capturekit.core.config.scenario import apply_override, scenario_from_dict
from capturekit.core.config.target import TRIANGULAR_SUPPORT
from capturekit.core.spatial.geometry import target_solids, target_support_frames
from capturekit.core.spatial.mesh import target_mesh
from capturekit.errors import ScenarioError
from capturekit.io.scenario_file import load_scenario, write_scenario
from tests.conftest import REPO

SHIPPED = ("paf-ring", "nozzle", "boom")


@pytest.fixture(scope="module")
def raw(paper_path):
    return tomllib.loads(paper_path.read_text())


def list_form(raw):
    """The paper's scenario with its [target.support] moved into [[target.features]]."""
    data = copy.deepcopy(raw)
    support = data["target"].pop("support")
    data["target"]["features"] = [{"kind": TRIANGULAR_SUPPORT, "dimensions": support}]
    return data


def test_the_older_support_table_is_the_first_feature(paper, raw):
    (feature,) = paper.target.features
    assert feature.kind == feature.name == TRIANGULAR_SUPPORT
    assert feature.face is Face.BODY and feature.identity_placement
    s = paper.target.support
    assert feature.dimensions is s  # the body frame is its frame: the very same record
    want = raw["target"]["support"]
    assert (s.apex, s.upper_vertex, s.lower_vertex) == tuple(
        tuple(want[k]) for k in ("apex", "upper_vertex", "lower_vertex")
    )
    assert (s.bar_width, s.bar_thickness) == (want["bar_width"], want["bar_thickness"])


def test_list_form_is_the_same_target(paper, raw):
    sc = scenario_from_dict(list_form(raw))
    assert sc == paper and sc.digest() == paper.digest()
    for a, b in zip(target_solids(sc.target), target_solids(paper.target), strict=True):
        assert a.name == b.name
        np.testing.assert_array_equal(a.T_body_from_solid, b.T_body_from_solid)
    np.testing.assert_array_equal(
        target_mesh(sc.target).positions_xyz, target_mesh(paper.target).positions_xyz
    )
    np.testing.assert_array_equal(
        target_support_frames(sc.target).T_points_from_cap,
        target_support_frames(paper.target).T_points_from_cap,
    )


def test_resolved_scenario_round_trips_through_toml(tmp_path):
    for name in ("paper2010", *SHIPPED):
        sc = load_scenario(REPO / "pipelines" / f"{name}.toml")
        write_scenario(tmp_path / f"{name}.toml", sc)
        again = load_scenario(tmp_path / f"{name}.toml")
        assert again == sc and again.digest() == sc.digest()


def test_shipped_scenarios_have_their_features():
    kinds = {}
    for name in SHIPPED:
        sc = load_scenario(REPO / "pipelines" / f"{name}.toml")
        kinds[name] = [f.kind for f in sc.target.features]
    assert kinds == {
        "paf-ring": [TRIANGULAR_SUPPORT, "body_contour", "paf_ring"],
        "nozzle": [TRIANGULAR_SUPPORT, "body_contour", "nozzle"],
        "boom": [TRIANGULAR_SUPPORT, "body_contour", "boom"],
    }
    ring = load_scenario(REPO / "pipelines" / "paf-ring.toml").target.features[2]
    assert ring.dimensions.diameter == 1.194 and ring.face is Face.MINUS_X


def test_a_support_on_a_face_is_placed_in_the_body_frame():
    sc = load_scenario(REPO / "pipelines" / "paf-ring.toml")
    s = sc.target.support  # given on the +y face of the 1.8 m wide bus
    np.testing.assert_allclose(s.apex, [0.0, 0.9, 0.0], atol=1e-15)
    np.testing.assert_allclose(s.upper_vertex, [0.0, 1.4, -0.45], atol=1e-15)
    np.testing.assert_allclose(s.lower_vertex, [0.0, 1.4, 0.45], atol=1e-15)


@pytest.mark.parametrize("face", list(Face))
def test_face_frames_are_right_handed_and_on_their_face(face):
    size = (2.0, 1.8, 1.6)
    T = T_body_from_face(face, size)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    if face is Face.BODY:
        np.testing.assert_array_equal(T, np.eye(4))
        return
    axis = "xyz".index(face.value[1])
    sign = 1.0 if face.value[0] == "+" else -1.0
    np.testing.assert_array_equal(R[:, 2], sign * np.eye(3)[axis])  # z: the outward normal
    np.testing.assert_array_equal(T[:3, 3], sign * 0.5 * size[axis] * np.eye(3)[axis])


RING = {"kind": "paf_ring", "face": "-x", "dimensions": {"diameter": 0.937}}


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda t: t["features"].append({**RING, "kind": "ringg"}),
            "target.features[1].kind: expected one of ['body_contour', 'boom', 'nozzle', "
            "'paf_ring', 'triangular_support'], got 'ringg'",
        ),
        (
            lambda t: t["features"].append({**RING, "dimensions": {"diameter": -1.0}}),
            "target.features[1].dimensions.diameter: expected a value > 0.05, got -1.0",
        ),
        (
            lambda t: t["features"].append({**RING, "diameter": 1.194}),
            "target.features[1].diameter: unknown key",
        ),
        (
            lambda t: t["features"].append({**RING, "face": "top"}),
            "target.features[1].face: expected one of ['body', '+x', '-x', '+y', '-y', '+z', "
            "'-z'], got 'top'",
        ),
        (
            lambda t: t["features"].append({**RING, "dimensions": {"lip_width": 0.6}}),
            "target.features[1].dimensions.lip_width: expected less than the ring's radius "
            "0.597, got 0.6",
        ),
        (
            lambda t: t["features"].append({**RING, "dimensions": {"diameter": 1.194}}),
            "target.features[1]: a paf_ring 1.194 m across does not fit on face -x of the "
            "[1.0, 1.0, 1.0] m bus, got 'paf_ring'",
        ),
        (
            lambda t: t["features"].append({"kind": "nozzle", "dimensions": {"exit_radius": 0.05}}),
            "target.features[1].dimensions.exit_radius: expected more than the throat radius",
        ),
        (
            lambda t: t["features"].extend([{"kind": "boom"}, {"kind": "boom"}]),
            "target.features[2].name: expected a unique name, got 'boom'",
        ),
        (
            lambda t: t["features"].append({"kind": "body_contour", "face": "-x"}),
            'target.features[1]: the body contour is the bus itself: expected face = "body"',
        ),
        (
            lambda t: t["features"][0].update(capture={"position": [0.0, 0.0, 0.1]}),
            "target.features[0].capture: a triangular_support's Σ_Cap follows from its geometry",
        ),
        (
            lambda t: t["features"][0]["dimensions"].update(apex=[0.0, 1.0, -0.45]),
            "target.features[0].dimensions: the support triangle is degenerate",
        ),
        (
            lambda t: t.update(features=[RING]),
            "target.features: expected exactly one triangular_support (Σ_R2 and the capture "
            "are defined on it), got 0",
        ),
        (
            lambda t: t["features"].append({"dimensions": {}}),
            "target.features[1].kind: missing required key",
        ),
        (
            lambda t: t.update(support={"bar_width": 0.04}),
            "target.support.apex: missing required key",
        ),
        (
            lambda t: t.update(support=copy.deepcopy(t["features"][0]["dimensions"])),
            "target.support: the triangular support is also target.features[0]; give it once",
        ),
    ],
)
def test_bad_features_name_key_and_value(raw, edit, message):
    data = list_form(raw)
    edit(data["target"])
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    assert str(info.value).startswith(message)
    assert "\n" not in str(info.value)


def test_the_older_form_keeps_its_key_in_errors(raw):
    data = copy.deepcopy(raw)
    apply_override(data, "target.support.bar_width", -1.0)
    with pytest.raises(ScenarioError, match=r"^target\.support\.bar_width: expected a value > 0"):
        scenario_from_dict(data)
    with pytest.raises(ScenarioError, match=r"^--set target\.support\.bar_width: expected"):
        load_scenario(None, ["target.support.bar_width=-1.0"])


def test_the_paper_scenario_is_written_back_in_its_own_form(paper, raw):
    """One triangular support in the body frame is written as [target.support]: the
    paper's resolved scenario, and its digest, are those of before the feature list."""
    target = paper.to_dict()["target"]
    assert "features" not in target and target["support"] == raw["target"]["support"]
    assert list(target).index("support") == list(raw["target"]).index("support")
    ring = load_scenario(REPO / "pipelines" / "paf-ring.toml").to_dict()["target"]
    assert "support" not in ring and ring["features"][0]["kind"] == TRIANGULAR_SUPPORT
