"""The chaser's lamp (``render.lamp``): the renderer lights the scene as the vision's model
(``vision.walls.Illumination.lamp``) says, 1/r² and inside its cone only; off, the images
are those without it."""

from __future__ import annotations

import numpy as np
import pytest

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.camera.pinhole import PinholeCamera, project, projection_matrix
from capturekit.core.mission.scene import initial_state
from capturekit.errors import ScenarioError
from capturekit.io.scenario_file import load_scenario
from capturekit.vision.walls import Illumination

moderngl = pytest.importorskip("moderngl")

from capturekit.render.renderer import Renderer  # noqa: E402

DARK = ["render.sun_irradiance=0.0", "render.ambient=0.0", "render.stars=0"]


def _illumination(sc) -> Illumination:
    lamp = sc.render.lamp
    return Illumination(
        np.array([1.0, 0.0, 0.0]),
        0.0,
        0.0,
        lamp_irradiance=lamp.irradiance,
        lamp_position_r1=np.asarray(lamp.position, float),
        lamp_direction_r1=np.asarray(lamp.direction, float),
        lamp_cone=lamp.cone_cosines(),
    )


@pytest.mark.parametrize(
    ("range_m", "position"), [(4.7, "[0.0, 0.0, 0.0]"), (2.5, "[0.0, 0.1, -0.05]")]
)
def test_the_bus_face_is_lit_as_the_model_says(range_m, position):
    sc = load_scenario(
        None,
        [
            *DARK,
            "render.lamp.irradiance=6.0",
            f"render.lamp.position={position}",
            f"chaser.initial.position=[{-range_m - 0.5}, 0.15, -0.3]",
        ],
    )
    state = initial_state(sc)
    img = Renderer(sc).render_state(state, "base_left")
    # Points on the bus's face towards the chaser (−x of the body), in Σ_O2 and Σ_R1.
    T_o2_t = state.bodies["target"]
    pts_t = np.array([[-0.5, y, z] for y in (-0.25, 0.0, 0.2) for z in (-0.25, 0.0, 0.25)])
    pts_o2 = pts_t @ T_o2_t[:3, :3].T + T_o2_t[:3, 3]
    T_o2_r1 = state.bodies["base"] @ ArmGeometry.from_config(sc.chaser).T_base_from_r1
    T_r1_o2 = np.linalg.inv(T_o2_r1)
    pts_r1 = pts_o2 @ T_r1_o2[:3, :3].T + T_r1_o2[:3, 3]
    normal_r1 = T_r1_o2[:3, :3] @ (T_o2_t[:3, :3] @ [-1.0, 0.0, 0.0])
    expected = 255.0 * sc.render.albedo.bus * _illumination(sc).lamp(normal_r1[None], pts_r1)
    K = PinholeCamera.from_config(sc.cameras).K
    uv = project(projection_matrix(K, state.cameras["base_left"]), pts_o2)
    inside = np.all((uv > 5.0) & (uv < np.array(img.shape[::-1]) - 5.0), axis=1)
    assert inside.sum() >= 4
    uv, expected = uv[inside], expected[inside]
    seen = img[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
    assert np.all(expected > 10.0)
    # One pixel's area about each point: the 1/r² and the angle change little over it.
    np.testing.assert_allclose(seen, expected, rtol=0.01)


def test_outside_its_cone_or_off_it_lights_nothing():
    dark = Renderer(load_scenario(None, DARK))
    state = initial_state(dark.scenario)
    off = dark.render_state(state, "base_left")
    away = Renderer(
        load_scenario(
            None, [*DARK, "render.lamp.irradiance=6.0", "render.lamp.direction=[-1, 0, 0]"]
        )
    ).render_state(state, "base_left")
    on = Renderer(load_scenario(None, [*DARK, "render.lamp.irradiance=6.0"])).render_state(
        state, "base_left"
    )
    assert np.array_equal(away, off)
    assert on.max() > 20.0 and off.max() == 0.0


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("render.lamp.direction=[0, 0, 0]", "render.lamp.direction"),
        ("render.lamp.edge_deg=20.0", "render.lamp.edge_deg"),
        ("render.lamp.irradiance=-1.0", "render.lamp.irradiance"),
    ],
)
def test_a_bad_lamp_names_its_key(override, key):
    extra = ["render.lamp.half_angle_deg=80.0"] if "edge_deg" in override else []
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load_scenario(None, [*extra, override])
