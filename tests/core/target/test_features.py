"""The built-in feature kinds' geometry: meshes, collision solids, capture frames, placement."""

import math

import numpy as np
import pytest

from capturekit.core.config.features import FeatureConfig
from capturekit.core.spatial.geometry import SolidKind, target_solids
from capturekit.core.spatial.mesh import Material, target_mesh
from capturekit.core.spatial.shapes import revolved_mesh
from capturekit.core.target.features import (
    contour_vertices,
    feature_frames,
    feature_named,
)
from capturekit.core.target.kinds import feature_kind, kind_names
from capturekit.io.scenario_file import load_scenario
from tests.conftest import REPO


def scenario(name):
    return load_scenario(REPO / "pipelines" / f"{name}.toml")


def feature(kind, **dims):
    return FeatureConfig.from_plain({"kind": kind, "dimensions": dims}, "f")


def radii_z(mesh):
    p = mesh.positions_xyz.astype(float)
    return np.hypot(p[:, 0], p[:, 1]), p[:, 2]


def test_builtin_kinds_are_registered():
    assert set(kind_names()) >= {"triangular_support", "paf_ring", "nozzle", "boom", "body_contour"}


def test_ring_mesh_is_the_lip():
    f = feature("paf_ring", diameter=1.194, lip_width=0.04, lip_height=0.06, segments=64)
    mesh = feature_kind("paf_ring").mesh(f, int(Material.SUPPORT))
    r, z = radii_z(mesh)
    on_a_wall = np.isclose(r, 0.597, atol=1e-6) | np.isclose(r, 0.557, atol=1e-6)
    assert on_a_wall.all()
    assert (np.isclose(z, 0.0, atol=1e-7) | np.isclose(z, 0.06, atol=1e-7)).all()
    assert mesh.n_triangles == 4 * 2 * 64  # two walls, two ends
    np.testing.assert_allclose(np.linalg.norm(mesh.normals_xyz, axis=1), 1.0, atol=1e-6)
    assert (mesh.material == Material.SUPPORT).all()


def test_nozzle_mesh_is_a_divergent_cone():
    f = feature("nozzle", throat_radius=0.05, exit_radius=0.3, length=0.5, wall_thickness=0.01)
    r, z = radii_z(feature_kind("nozzle").mesh(f, 0))
    inner = 0.05 + 0.25 * z / 0.5
    on = np.isclose(r, inner, atol=1e-6) | np.isclose(r, inner + 0.01, atol=1e-6)
    at_throat_disc = np.isclose(z, 0.0, atol=1e-7) & (r <= 0.05 + 1e-6)
    assert (on | at_throat_disc).all()
    assert z.min() == pytest.approx(0.0, abs=1e-7) and z.max() == pytest.approx(0.5, abs=1e-6)


def test_revolved_mesh_drops_the_triangles_on_its_axis():
    mesh = revolved_mesh([(0.0, 0.0), (0.1, 0.0), (0.1, 1.0), (0.0, 1.0)], 0, 12)
    assert mesh.n_triangles == 12 * 4  # caps: one triangle per facet, side: two
    assert np.isfinite(mesh.normals_xyz).all()


def test_ring_collision_boxes_close_the_lip():
    f = feature("paf_ring", diameter=1.194, lip_width=0.04, lip_height=0.06)
    solids = feature_kind("paf_ring").solids(f)
    assert len(solids) == 48 and all(s.kind is SolidKind.BOX for s in solids)
    # Every point of the lip's cross-section, all the way round, lies in some box.
    phi = np.linspace(0.0, 2.0 * np.pi, 997)
    for r, zz in ((0.595, 0.001), (0.559, 0.059), (0.577, 0.03)):
        pts = np.column_stack([r * np.cos(phi), r * np.sin(phi), np.full_like(phi, zz)])
        inside = np.zeros(len(pts), bool)
        for s in solids:
            local = (pts - s.T_body_from_solid[:3, 3]) @ s.T_body_from_solid[:3, :3]
            inside |= np.all(np.abs(local) <= 0.5 * s.size + 1e-12, axis=1)
        assert inside.all()


def test_capture_frames_are_rotations_on_the_feature():
    cases = {
        "paf_ring": (feature("paf_ring", diameter=1.0, lip_width=0.04, lip_height=0.06),
                     [0.48, 0.0, 0.03]),
        "nozzle": (feature("nozzle"), [0.0, 0.0, 0.0]),
        "boom": (feature("boom", length=1.5), [0.0, 0.0, 0.75]),
    }  # fmt: skip
    for kind, (f, origin) in cases.items():
        T = feature_kind(kind).capture_frame(f)
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(T[:3, 3], origin, atol=1e-12)
        # o_Cap (the grasp or probe axis) points into the feature: along −z_F, or −x_F.
        assert R[:, 1] @ ([0, 0, 1] if kind != "boom" else [1, 0, 0]) == pytest.approx(-1.0)
    assert feature_kind("body_contour").capture_frame(feature("body_contour")) is None


def test_features_are_placed_on_their_face():
    sc = scenario("paf-ring")
    ring = feature_named(sc.target, "paf")
    fr = feature_frames(sc.target, ring)
    np.testing.assert_allclose(fr.T_body_from_feature[:3, 3], [-1.0, 0.0, 0.0])
    np.testing.assert_allclose(fr.T_body_from_feature[:3, 2], [-1.0, 0.0, 0.0])  # axis out
    # Σ_Cap on the lip at +x_F = +y of the body, half the lip's height out of the face.
    np.testing.assert_allclose(fr.T_body_from_cap[:3, 3], [-1.03, 0.577, 0.0], atol=1e-12)
    boom = feature_frames(scenario("boom").target, feature_named(scenario("boom").target,
                                                                  "antenna_boom"))  # fmt: skip
    np.testing.assert_allclose(boom.T_body_from_feature[:3, 3], [-0.55, 0.0, -0.7], atol=1e-12)
    np.testing.assert_allclose(boom.T_body_from_cap[:3, 3], [-0.55, 0.0, -1.45], atol=1e-12)
    # Turned about its axis so that the grasp comes from −x of the body, the chaser's side.
    np.testing.assert_allclose(boom.T_body_from_cap[:3, 1], [1.0, 0.0, 0.0], atol=1e-12)


def test_target_solids_and_mesh_carry_the_features():
    paper, ring = load_scenario(), scenario("paf-ring")
    n_paper = len(target_solids(paper.target))
    solids = target_solids(ring.target)
    extra = [s for s in solids if s.feature]
    assert len(solids) == n_paper + 48 and len(extra) == 48
    assert [s.name for s in solids[:n_paper]] == [s.name for s in target_solids(paper.target)]
    assert {s.feature for s in extra} == {"paf"} and extra[0].name == "paf_lip_0"
    # The renderer draws the ring's own mesh, not its collision boxes.
    lip = feature_kind("paf_ring").mesh(feature_named(ring.target, "paf"), 0)
    assert target_mesh(ring.target).n_triangles == target_mesh(paper.target).n_triangles + (
        lip.n_triangles
    )
    p = target_mesh(ring.target).positions_xyz[-lip.positions_xyz.shape[0] :]
    assert p[:, 0].min() == pytest.approx(-1.06, abs=1e-6)  # 60 mm proud of the −x face


def test_body_contour_vertices():
    v = contour_vertices(scenario("nozzle").target)
    assert v.shape == (8, 3)
    np.testing.assert_array_equal(np.abs(v), 0.8)
    assert len({tuple(x) for x in v}) == 8


def test_revolved_solids_are_wound_outwards():
    """The renderer culls the faces of closed solids wound away from the eye: each feature
    solid's triangles wind outwards (their face normals with it), so its enclosed volume
    by the divergence theorem is positive and the solid's own."""
    from capturekit.core.spatial.shapes import frustum_shell_mesh, rod_mesh, tube_mesh

    def volume(mesh):
        t = mesh.positions_xyz.reshape(-1, 3, 3).astype(float)
        wound = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        normals = mesh.normals_xyz.reshape(-1, 3, 3)[:, 0]
        assert np.all(np.einsum("ij,ij->i", wound, normals) > 0.0)
        return float(np.sum(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2]))) / 6.0)

    r0, r1, length, wall = 0.05, 0.3, 0.5, 0.008

    # The conical shell's volume: the outer frustum's less the inner's (walls along r).
    def frustum(a, b):
        return math.pi * length * (a * a + a * b + b * b) / 3.0

    shell = frustum(r0 + wall, r1 + wall) - frustum(r0, r1)
    assert volume(frustum_shell_mesh(r0, r1, length, wall, 0, 1024)) == pytest.approx(
        shell, rel=1e-3
    )
    tube = math.pi * (0.597**2 - 0.557**2) * 0.06
    assert volume(tube_mesh(0.597, 0.557, 0.0, 0.06, 0, 1024)) == pytest.approx(tube, rel=1e-3)
    rod = math.pi * 0.015**2 * 1.5
    assert volume(rod_mesh(0.015, 1.5, 0, 1024)) == pytest.approx(rod, rel=1e-3)
