"""The renderer draws the target's features (core's target_mesh carries them)."""

import copy

import numpy as np
import pytest

from capturekit.core.camera.calibration import true_calibration
from capturekit.core.camera.conics import circle_conic, sampson_distance
from capturekit.core.config.scenario import scenario_from_dict
from capturekit.core.mission.scene import initial_state
from capturekit.io.scenario_file import read_scenario_dict
from tests.conftest import REPO

pytest.importorskip("moderngl")


def test_the_ring_is_drawn_where_it_projects():
    from capturekit.render.renderer import Renderer

    raw = read_scenario_dict(REPO / "pipelines" / "paf-ring.toml")
    raw["render"]["stars"] = 0
    with_ring = scenario_from_dict(raw)
    bare = copy.deepcopy(raw)
    bare["target"]["features"] = [f for f in bare["target"]["features"] if f["kind"] != "paf_ring"]
    without = scenario_from_dict(bare)
    state = initial_state(with_ring)
    images = []
    for sc in (with_ring, without):
        r = Renderer(sc)
        images.append(r.render_state(state, "base_left").astype(float))
        r.release()
    diff = np.argwhere(np.abs(images[0] - images[1]) > 8.0)[:, ::-1] + 0.0  # (u, v)
    assert len(diff) > 500  # the lip, 40 mm at about 4.5 m: 7 px wide all round
    # Every changed pixel lies on the lip: between its outer and inner edges, front or base.
    cal = true_calibration(with_ring)
    ring = with_ring.target.features[2]
    T = (
        np.linalg.inv(state.cameras["base_left"] @ np.linalg.inv(cal.T_r1_from_left))
        @ state.bodies["target"]
        @ ring.T_body_from_feature(with_ring.target.body_size)
    )
    d = ring.dimensions
    dist = np.min(
        [
            np.abs(
                sampson_distance(
                    circle_conic(cal.C_left, T[:3, 3] + z * T[:3, 2], T[:3, 2], r), diff
                )
            )
            for r in (d.outer_radius, d.inner_radius)
            for z in (0.0, d.lip_height)
        ],
        axis=0,
    )
    inside_lip = dist < 8.0  # within the lip's width (~7 px) of one of its four circles
    assert inside_lip.mean() > 0.99
