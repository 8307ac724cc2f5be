"""Offscreen OpenGL rendering of the camera images with moderngl on a headless EGL context.

On CPU-only machines EGL runs on Mesa's llvmpipe; where a GPU driver provides EGL, the same
code runs on the GPU. No display is needed. The illumination model (docs/rendering.md):

    grey = 255 · exposure · albedo · (ambient + sun_irradiance · max(0, n · s))

with n the outward surface normal and s the unit vector towards the Sun, both in Σ_O2:
Lambertian surfaces lit by a directional Sun and a uniform diffuse fill. Stars are point
sources at infinity; the optional Earth is a Lambertian sphere at nadir. Output images are
float32 grey levels before noise and quantization (``core.camera.noise``). A camera with lens
distortion gets the ideal image resampled through its lens model (``render.distortion``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, cast

import moderngl
import numpy as np

from capturekit.core.camera.pinhole import PinholeCamera
from capturekit.core.config.scenario import RenderConfig, Scenario
from capturekit.core.mission.scene import SceneState
from capturekit.core.spatial.frames import FloatArray, invert_transform
from capturekit.core.spatial.mesh import (
    Material,
    Mesh,
    board_mesh,
    chaser_meshes,
    sphere_mesh,
    target_mesh,
)
from capturekit.errors import CaptureKitError
from capturekit.render.distortion import distortion_maps, ideal_margin_px

log = logging.getLogger(__name__)

_VERTEX = """
#version 330
uniform mat4 mvp;
uniform mat4 model;
in vec3 in_pos;
in vec3 in_normal;
in vec2 in_uv;
in float in_material;
out vec3 v_world;
out vec3 v_normal;
out vec2 v_uv;
flat out int v_material;
void main() {
    vec4 world = model * vec4(in_pos, 1.0);
    v_world = world.xyz;
    v_normal = mat3(model) * in_normal;
    v_uv = in_uv;
    v_material = int(in_material + 0.5);
    gl_Position = mvp * vec4(in_pos, 1.0);
}
"""

_FRAGMENT = """
#version 330
uniform vec3 eye;
uniform vec3 sun;
uniform float sun_irradiance;
uniform float ambient;
uniform float gain;
uniform float albedo[8];
uniform float panel_grid_albedo;
uniform float panel_cell;
uniform float panel_grid_line_width_m;
uniform float marker_albedo;
uniform vec2 marker_origin;
uniform float marker_spacing;
uniform float marker_radius;
uniform int marker_rows;
uniform int marker_cols;
in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
flat in int v_material;
out float grey;

// Analytic coverage of a shape with signed distance d (negative inside), in uv units:
// the fraction of the pixel footprint inside, for straight or gently curved edges.
float coverage(float d, float footprint) {
    return clamp(0.5 - d / max(footprint, 1e-9), 0.0, 1.0);
}

void main() {
    vec3 n = normalize(v_normal);
    // Closed opaque solids: the visible side of a face looks at the eye.
    if (dot(n, eye - v_world) < 0.0) n = -n;
    float a = albedo[v_material];
    float fw = length(fwidth(v_uv));
    if (v_material == 1) {  // solar panel: cells in a metal grid
        vec2 c = v_uv / panel_cell;
        vec2 f = abs(fract(c + 0.5) - 0.5) * panel_cell;  // distance to nearest grid line
        float d = min(f.x, f.y) - 0.5 * panel_grid_line_width_m;
        a = mix(a, panel_grid_albedo, coverage(d, fw));
    } else if (v_material == 5) {  // calibration board: circular markers on white
        vec2 g = (v_uv - marker_origin) / marker_spacing;
        vec2 k = clamp(floor(g + 0.5), vec2(0.0), vec2(marker_cols - 1, marker_rows - 1));
        float d = length(v_uv - (marker_origin + k * marker_spacing)) - marker_radius;
        a = mix(a, marker_albedo, coverage(d, fw));
    }
    float light = ambient + sun_irradiance * max(dot(n, sun), 0.0);
    grey = gain * a * light;
}
"""

_STAR_VERTEX = """
#version 330
uniform mat4 view_projection;
in vec3 in_dir;
in float in_level;
out float v_level;
void main() {
    v_level = in_level;
    vec4 p = view_projection * vec4(in_dir, 0.0);  // a point at infinity
    gl_Position = vec4(p.xy, p.w * 0.999999, p.w);
    gl_PointSize = 1.0;
}
"""

_STAR_FRAGMENT = """
#version 330
in float v_level;
out float grey;
void main() { grey = v_level; }
"""


def gl_projection(K: FloatArray, width: int, height: int, near: float, far: float) -> FloatArray:
    """OpenGL projection equal to the pinhole K of an OpenCV camera (x right, y down,
    z forward), pixel (0, 0) at the centre of the top-left pixel; the eye frame is the
    optical frame with y and z flipped."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 2] = 1.0 - (2.0 * cx + 1.0) / width
    P[1, 1] = 2.0 * fy / height
    P[1, 2] = (2.0 * cy + 1.0) / height - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def _uniform(program: moderngl.Program, name: str) -> moderngl.Uniform:
    return cast(moderngl.Uniform, program[name])


def _set(program: moderngl.Program, name: str, value: Any) -> None:
    _uniform(program, name).value = value


def _write(program: moderngl.Program, name: str, data: bytes) -> None:
    _uniform(program, name).write(data)


@dataclass(frozen=True)
class RenderItem:
    """What to draw and where: a mesh name and its pose in Σ_O2."""

    name: str
    T_o2_from_body: FloatArray


def create_context() -> moderngl.Context:
    """A headless EGL context (GPU driver where present, Mesa llvmpipe otherwise)."""
    try:
        return moderngl.create_context(standalone=True, backend="egl")  # type: ignore[arg-type]
    except Exception as exc:  # moderngl raises plain Exceptions for missing EGL/drivers
        raise CaptureKitError(f"cannot create a headless OpenGL (EGL) context: {exc}") from None


class Renderer:
    """Renders float32 grey-level images of the scenario's scene for one camera model."""

    def __init__(
        self,
        scenario: Scenario,
        camera: PinholeCamera | None = None,
        ctx: moderngl.Context | None = None,
    ):
        self.scenario = scenario
        self.config: RenderConfig = scenario.render
        self.camera = camera or PinholeCamera.from_config(scenario.cameras)
        self.ctx = ctx or create_context()
        log.debug("OpenGL renderer: %s", self.ctx.info.get("GL_RENDERER"))
        ctx = self.ctx
        self.program = ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        self.star_program = ctx.program(vertex_shader=_STAR_VERTEX, fragment_shader=_STAR_FRAGMENT)
        self._vaos: dict[str, moderngl.VertexArray] = {}
        self.add_mesh("target", target_mesh(scenario.target))
        for i, mesh in enumerate(chaser_meshes(scenario.chaser)):
            self.add_mesh("base" if i == 0 else f"link{i}", mesh)
        self._stars = self._make_stars()
        if self.config.earth:
            self.add_mesh("earth", sphere_mesh(Material.EARTH))
        w, h = self.camera.width_px, self.camera.height_px
        K = self.camera.K
        # A distorted camera: the ideal pinhole image is drawn with a margin wide enough for
        # every distorted pixel's ray, and resampled (docs/rendering.md, camera model).
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        if self.camera.distorted:
            map_x, map_y = distortion_maps(K, self.camera.distortion, w, h)
            m = ideal_margin_px(map_x, map_y, w, h)
            self._maps = (map_x + np.float32(m), map_y + np.float32(m))
            w, h = w + 2 * m, h + 2 * m
            K = K.copy()
            K[0, 2] += m
            K[1, 2] += m
        self._size = (w, h)
        samples = min(self.config.msaa_samples, ctx.max_samples)
        self._fbo_ms = ctx.framebuffer(
            [ctx.renderbuffer((w, h), components=1, samples=samples, dtype="f4")],
            ctx.depth_renderbuffer((w, h), samples=samples),
        )
        self._fbo = ctx.framebuffer([ctx.renderbuffer((w, h), components=1, dtype="f4")])
        self.P = gl_projection(K, w, h, self.config.near, self.config.far)
        self._set_lighting()

    def add_mesh(self, name: str, mesh: Mesh) -> None:
        """Upload a mesh (in its body frame) under a name."""
        data = np.hstack(
            [mesh.positions_xyz, mesh.normals_xyz, mesh.uv, mesh.material[:, None]]
        ).astype("f4")
        vbo = self.ctx.buffer(data.tobytes())
        self._vaos[name] = self.ctx.vertex_array(
            self.program, [(vbo, "3f 3f 2f 1f", "in_pos", "in_normal", "in_uv", "in_material")]
        )

    def add_calibration_board(
        self, rows: int, cols: int, spacing_m: float, diameter_m: float, margin_m: float
    ) -> None:
        """A planar board of rows × cols circular markers (docs/rendering.md)."""
        width = 2 * margin_m + (cols - 1) * spacing_m
        height = 2 * margin_m + (rows - 1) * spacing_m
        self.add_mesh("board", board_mesh(width, height))
        prog = self.program
        _set(prog, "marker_origin", (margin_m, margin_m))
        _set(prog, "marker_spacing", spacing_m)
        _set(prog, "marker_radius", 0.5 * diameter_m)
        _set(prog, "marker_rows", rows)
        _set(prog, "marker_cols", cols)

    def _set_lighting(self) -> None:
        c, prog = self.config, self.program
        sun = np.asarray(c.sun_direction, dtype=float)
        _set(prog, "sun", tuple(sun / np.linalg.norm(sun)))
        _set(prog, "sun_irradiance", c.sun_irradiance)
        _set(prog, "ambient", c.ambient)
        _set(prog, "gain", 255.0 * c.exposure)
        alb = c.albedo
        values = [0.0] * 8
        values[Material.BUS], values[Material.PANEL] = alb.bus, alb.panel
        values[Material.SUPPORT], values[Material.ARM] = alb.support, alb.arm
        values[Material.BASE], values[Material.BOARD] = alb.base, alb.board_white
        values[Material.EARTH] = c.earth_albedo
        _set(prog, "albedo", values)
        _set(prog, "panel_grid_albedo", alb.panel_grid)
        _set(prog, "panel_cell", c.panel_cell)
        _set(prog, "panel_grid_line_width_m", c.panel_grid_line_width_m)
        _set(prog, "marker_albedo", alb.board_marker)

    def set_sun_direction(self, sun_direction_o2: FloatArray) -> None:
        """Light the next images from another direction (Σ_O2; normalised here), without a
        new context: the viewpoint sweep of ``bench vision``."""
        sun = np.asarray(sun_direction_o2, dtype=float)
        _set(self.program, "sun", tuple(float(x) for x in sun / np.linalg.norm(sun)))

    def _make_stars(self) -> moderngl.VertexArray | None:
        n = self.config.stars
        if n == 0:
            return None
        # A fixed sky, independent of the run's seed: the same stars in every run.
        rng = np.random.default_rng(20100705)
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        # Few bright stars, many faint ones (a steep magnitude distribution).
        level = self.config.star_brightness * rng.power(0.25, size=n)
        data = np.hstack([d, level[:, None]]).astype("f4")
        vbo = self.ctx.buffer(data.tobytes())
        return self.ctx.vertex_array(self.star_program, [(vbo, "3f 1f", "in_dir", "in_level")])

    def render(self, T_o2_from_camera: FloatArray, items: list[RenderItem]) -> np.ndarray:
        """A (height, width) float32 image in grey levels, row 0 at the top."""
        ctx = self.ctx
        view = _CV_TO_GL @ invert_transform(T_o2_from_camera)
        vp = self.P @ view
        self._fbo_ms.use()
        ctx.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        if self._stars is not None:
            ctx.disable(moderngl.DEPTH_TEST)
            ctx.enable(moderngl.PROGRAM_POINT_SIZE)
            _write(self.star_program, "view_projection", vp.T.astype("f4").tobytes())
            self._stars.render(moderngl.POINTS)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        _set(self.program, "eye", tuple(T_o2_from_camera[:3, 3]))
        if self.config.earth:
            items = [RenderItem("earth", self._earth_model(T_o2_from_camera)), *items]
        for item in items:
            model = item.T_o2_from_body
            _write(self.program, "model", model.T.astype("f4").tobytes())
            _write(self.program, "mvp", (vp @ model).T.astype("f4").tobytes())
            self._vaos[item.name].render(moderngl.TRIANGLES)
        ctx.copy_framebuffer(self._fbo, self._fbo_ms)
        raw = self._fbo.read(components=1, dtype="f4")
        img = np.frombuffer(raw, dtype=np.float32).reshape(self._size[1], self._size[0])
        if self._maps is None:
            return np.ascontiguousarray(img[::-1])
        import cv2

        return np.asarray(
            cv2.remap(
                np.ascontiguousarray(img[::-1]),
                *self._maps,
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0.0,
            )
        )

    def _earth_model(self, T_o2_from_camera: FloatArray) -> FloatArray:
        """The Earth at nadir (+z of Σ_O2) with its true angular size, drawn as a sphere far
        behind the scene (a sphere of radius ρ·D at distance D subtends the same angle as
        the Earth's R at the orbit's radius R + h, for ρ = R / (R + h))."""
        orbit = self.scenario.orbit
        rho = orbit.earth_radius_km / (orbit.earth_radius_km + orbit.altitude_km)
        distance = 0.5 * self.config.far
        model = np.eye(4)
        model[:3, :3] *= rho * distance
        model[:3, 3] = T_o2_from_camera[:3, 3] + np.array([0.0, 0.0, distance])
        return model

    def render_state(self, state: SceneState, camera: str) -> np.ndarray:
        """The image of one of the scene's cameras (see ``core.mission.scene``)."""
        items = [RenderItem(name, T) for name, T in state.bodies.items()]
        return self.render(state.cameras[camera], items)

    def release(self) -> None:
        self.ctx.release()
