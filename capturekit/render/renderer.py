"""Offscreen OpenGL rendering of the camera images with moderngl on a headless EGL context.

On CPU-only machines EGL runs on Mesa's llvmpipe; where a GPU driver provides EGL, the same
code runs on the GPU. No display is needed. The illumination model (docs/rendering.md):

    grey = 255 · exposure · albedo · (ambient + sun_irradiance · max(0, n · s))

with n the outward surface normal and s the unit vector towards the Sun, both in Σ_O2:
Lambertian surfaces lit by a directional Sun and a uniform diffuse fill. Stars are point
sources at infinity; the optional Earth is a Lambertian sphere at nadir. ``render`` gives
float32 grey levels before noise and quantization (``core.camera.noise``); ``render_noisy``
the camera's 8-bit image, its noise drawn in the last shader pass (``render.shaders``). A
camera with lens distortion gets the ideal image resampled through its lens model
(``render.distortion``). Edges are anti-aliased analytically (``render.edges``) or by
multisampling (``render.antialiasing``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, cast

import moderngl
import numpy as np

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.camera.noise import noise_moments, philox_key
from capturekit.core.camera.pinhole import PinholeCamera
from capturekit.core.camera.pixel_box import PixelBox
from capturekit.core.config.scenario import Antialiasing, NoiseConfig, RenderConfig, Scenario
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
from capturekit.errors import CaptureKitError, ScenarioError
from capturekit.render import shaders
from capturekit.render.distortion import distortion_maps, ideal_margin_px
from capturekit.render.edges import mesh_edges
from capturekit.render.targets import Targets

log = logging.getLogger(__name__)

_FACE_IDS = 1 << 16  # faces a renderer's meshes may have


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


def _texel_viewport(box: PixelBox, height: int) -> tuple[int, int, int, int]:
    """Pass 3's texels (four pixels of a row each) that hold a box aligned to them, as an
    OpenGL viewport (x, y from the bottom, width, height)."""
    t0, t1 = box.col0 // 4, -(-box.col1 // 4)
    return (t0, height - box.row1, t1 - t0, box.row1 - box.row0)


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
    """Renders images of the scenario's scene for one camera model: float32 grey levels
    (``render``) or the camera's noisy 8-bit image (``render_noisy``)."""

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
        self.make_current()
        log.debug("OpenGL renderer: %s", self.ctx.info.get("GL_RENDERER"))
        ctx = self.ctx
        self.analytic = self.config.antialiasing is Antialiasing.ANALYTIC
        self.program = ctx.program(
            vertex_shader=shaders.SCENE_VERTEX, fragment_shader=shaders.SCENE_FRAGMENT
        )
        self.star_program = ctx.program(
            vertex_shader=shaders.STAR_VERTEX, fragment_shader=shaders.STAR_FRAGMENT
        )
        self.edge_program = ctx.program(
            vertex_shader=shaders.EDGE_VERTEX,
            geometry_shader=shaders.EDGE_GEOMETRY,
            fragment_shader=shaders.EDGE_FRAGMENT,
        )
        self._post_noisy: moderngl.Program | None = None  # compiled on first use
        self._vaos: dict[str, moderngl.VertexArray] = {}
        self._edge_vaos: dict[str, moderngl.VertexArray] = {}
        self._closed: set[str] = set()
        self._solids = self._faces = 1  # solids and faces of the meshes so far (0: space)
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
        samples = 0 if self.analytic else min(self.config.msaa_samples, ctx.max_samples)
        self._targets = Targets(
            ctx, self._size, (self.camera.width_px, self.camera.height_px), samples, self.analytic
        )
        self.P = gl_projection(K, w, h, self.config.near, self.config.far)
        self._post_vaos: dict[int, moderngl.VertexArray] = {}
        self._T_base_from_r1 = ArmGeometry.from_config(scenario.chaser).T_base_from_r1
        self._set_lighting()
        _set(self.star_program, "viewport", self._size)
        _set(self.star_program, "point_size", 2.0 if self.analytic else 1.0)
        _set(self.star_program, "box_filter", self.analytic)
        _set(self.edge_program, "viewport", self._size)
        _set(self.edge_program, "size", self._size)
        _set(self.edge_program, "grey_face_tex", 0)

    def make_current(self) -> None:
        """Make this renderer's context the thread's current one (a no-op if it is): a
        process may hold several renderers, each with its own context, and GL calls go to
        the current context whatever object they name."""
        self.ctx.__enter__()

    def add_mesh(self, name: str, mesh: Mesh) -> None:
        """Upload a mesh (in its body frame) under a name, with its solids, faces and
        feature edges (``render.edges``) for the analytic anti-aliasing: each pixel of pass 1
        gets the id ``solid · 2¹⁶ + face`` (both numbered across the renderer's meshes from
        1; 0 is space), exact in float32."""
        self.make_current()
        edges = mesh_edges(mesh)
        solid0, face0 = self._solids, self._faces
        self._solids += edges.n_solids
        self._faces += edges.n_faces
        if self._solids > 256 or self._faces > _FACE_IDS:
            raise CaptureKitError(
                f"render: {self._solids} solids and {self._faces} faces, more than the "
                f"256 and {_FACE_IDS} the face ids hold"
            )

        def ids(solid: np.ndarray, face: np.ndarray) -> np.ndarray:
            return ((solid0 + solid) * _FACE_IDS + face0 + face).astype("f4")

        face = np.repeat(ids(edges.triangle_solid, edges.triangle_face), 3)
        data = np.hstack(
            [mesh.positions_xyz, mesh.normals_xyz, mesh.uv, mesh.material[:, None], face[:, None]]
        ).astype("f4")
        vbo = self.ctx.buffer(data.tobytes())
        self._vaos[name] = self.ctx.vertex_array(
            self.program,
            [(vbo, "3f 3f 2f 1f 1f", "in_pos", "in_normal", "in_uv", "in_material", "in_face")],
        )
        e = edges.edges_xyz.shape[0]
        if e and not np.any(edges.edge_faces[:, 0] == edges.edge_faces[:, 1]):
            self._closed.add(name)  # no boundary edge: a closed surface, wound outwards
        if e == 0:
            return
        per_edge = np.hstack(
            [
                ids(edges.edge_solid[:, None], edges.edge_faces),
                (solid0 + edges.edge_solid)[:, None],
                edges.edge_normals.reshape(e, 6),
                edges.edge_inner_xyz.reshape(e, 6),
                edges.edge_materials,
            ]
        )
        lines = np.hstack([edges.edges_xyz.reshape(-1, 3), np.repeat(per_edge, 2, axis=0)])
        layout = "3f 2f 1f 3f 3f 3f 3f 2f"
        names = "in_pos in_faces in_solid in_normal_a in_normal_b in_inner_a in_inner_b"
        names += " in_materials"
        self._edge_vaos[name] = self.ctx.vertex_array(
            self.edge_program,
            [(self.ctx.buffer(lines.astype("f4").tobytes()), layout, *names.split())],
        )

    def add_calibration_board(
        self, rows: int, cols: int, spacing_m: float, diameter_m: float, margin_m: float
    ) -> None:
        """A planar board of rows × cols circular markers (docs/rendering.md)."""
        self.make_current()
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
        alb = c.albedo
        values = [0.0] * 8
        values[Material.BUS], values[Material.PANEL] = alb.bus, alb.panel
        values[Material.SUPPORT], values[Material.ARM] = alb.support, alb.arm
        values[Material.BASE], values[Material.BOARD] = alb.base, alb.board_white
        values[Material.EARTH] = c.earth_albedo
        for program in (prog, self.edge_program):  # the scene, and the edges' face shades
            _set(program, "sun_irradiance", c.sun_irradiance)
            _set(program, "ambient", c.ambient)
            _set(program, "gain", 255.0 * c.exposure)
            _set(program, "albedo", values)
        self.set_sun_direction(np.asarray(c.sun_direction, dtype=float))
        lamp = c.lamp
        for program in (prog, self.edge_program):
            _set(program, "lamp_irradiance", lamp.irradiance)
            _set(program, "lamp_cone", lamp.cone_cosines())
        _set(prog, "panel_grid_albedo", alb.panel_grid)
        _set(prog, "panel_cell", c.panel_cell)
        _set(prog, "panel_grid_line_width_m", c.panel_grid_line_width_m)
        _set(prog, "marker_albedo", alb.board_marker)

    def set_sun_direction(self, sun_direction_o2: FloatArray) -> None:
        """Light the next images from another direction (Σ_O2; normalised here), without a
        new context: the viewpoint sweep of ``bench vision``."""
        self.make_current()
        sun = np.asarray(sun_direction_o2, dtype=float)
        for program in (self.program, self.edge_program):
            _set(program, "sun", tuple(float(x) for x in sun / np.linalg.norm(sun)))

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

    def _draw(self, T_o2_from_camera: FloatArray, items: list[RenderItem]) -> None:
        """Pass 1 (the scene) and, analytic, pass 2 (the edges' coverage), or the
        multisampled scene and its resolve: the grey levels in ``Targets.grey``."""
        self.make_current()
        ctx, targets = self.ctx, self._targets
        view = _CV_TO_GL @ invert_transform(T_o2_from_camera)
        vp = self.P @ view
        targets.scene.use()
        ctx.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        if self._stars is not None:
            ctx.disable(moderngl.DEPTH_TEST)
            ctx.enable(moderngl.PROGRAM_POINT_SIZE)
            _write(self.star_program, "view_projection", vp.T.astype("f4").tobytes())
            self._stars.render(moderngl.POINTS)
        ctx.enable(moderngl.DEPTH_TEST)
        eye = tuple(float(x) for x in T_o2_from_camera[:3, 3])
        _set(self.program, "eye", eye)
        self._place_lamp(items)
        if self.config.earth:
            items = [RenderItem("earth", self._earth_model(T_o2_from_camera)), *items]
        mvps = []
        for item in items:
            model = item.T_o2_from_body.T.astype("f4").tobytes()
            mvp = (vp @ item.T_o2_from_body).T.astype("f4").tobytes()
            mvps.append((item.name, model, mvp))
            _write(self.program, "model", model)
            _write(self.program, "mvp", mvp)
            # A closed solid's faces turned away are behind its others: analytic, not drawn
            # (the multisampled path draws them, as it always has).
            if self.analytic and item.name in self._closed:
                ctx.enable(moderngl.CULL_FACE)
            else:
                ctx.disable(moderngl.CULL_FACE)
            self._vaos[item.name].render(moderngl.TRIANGLES)
        ctx.disable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        if not self.analytic:
            ctx.copy_framebuffer(targets.resolved, targets.scene)
            return
        targets.resolved.use()
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.ONE, moderngl.ONE
        targets.grey_face.use(location=0)
        _set(self.edge_program, "eye", eye)
        for name, model, mvp in mvps:
            if name in self._edge_vaos:
                _write(self.edge_program, "model", model)
                _write(self.edge_program, "mvp", mvp)
                self._edge_vaos[name].render(moderngl.LINES)
        ctx.disable(moderngl.BLEND)

    def _place_lamp(self, items: list[RenderItem]) -> None:
        """The lamp where the chaser's base is in this scene (``render.lamp`` is in Σ_R1);
        a scene without the base (a calibration board alone) is not lit by it."""
        lamp = self.config.lamp
        if not lamp.on:
            return
        T_o2_from_base = next((i.T_o2_from_body for i in items if i.name == "base"), None)
        irradiance = lamp.irradiance if T_o2_from_base is not None else 0.0
        if T_o2_from_base is not None:
            T = np.asarray(T_o2_from_base, float) @ self._T_base_from_r1
            d = T[:3, :3] @ np.asarray(lamp.direction, float)
            pos = T[:3, :3] @ np.asarray(lamp.position, float) + T[:3, 3]
            for program in (self.program, self.edge_program):
                _set(program, "lamp_pos", tuple(float(x) for x in pos))
                _set(program, "lamp_dir", tuple(float(x) for x in d / np.linalg.norm(d)))
        for program in (self.program, self.edge_program):
            _set(program, "lamp_irradiance", irradiance)

    def render(self, T_o2_from_camera: FloatArray, items: list[RenderItem]) -> np.ndarray:
        """A (height, width) float32 image in grey levels, row 0 at the top."""
        self._draw(T_o2_from_camera, items)
        raw = self._targets.resolved.read(components=1, dtype="f4")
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

    def render_noisy(
        self,
        T_o2_from_camera: FloatArray,
        items: list[RenderItem],
        noise: NoiseConfig,
        stream: tuple[int, int, int],
        region: PixelBox | None = None,
    ) -> np.ndarray:
        """The camera's (height, width) uint8 image, row 0 at the top: ``render``'s image
        with the ``counter`` generator's noise of ``stream`` = (seed, frame index, camera
        index) drawn in pass 3, bit for bit ``core.camera.noise.counter_noise`` of it
        (tests/render/test_noise.py).

        ``region``: only the pixels of that box are drawn and read back (widened to whole
        texels of pass 3); each equals the whole image's bit for bit, and the rest are 0
        (tests/render/test_regions.py). A camera with lens distortion draws every pixel."""
        self.make_current()
        targets = self._targets
        w, h = targets.out_size
        box = None if region is None or self._maps is not None else region.aligned(4, w)
        if box is None:
            return self._noisy_pass(T_o2_from_camera, items, noise, stream, None)
        if box.empty:
            return np.zeros((h, w), np.uint8)
        self._scissor(box)
        try:
            return self._noisy_pass(T_o2_from_camera, items, noise, stream, box)
        finally:
            self._scissor(None)

    def _scissor(self, box: PixelBox | None) -> None:
        """Limit the passes to ``box`` (None: the whole image). Pass 2 reads each pixel's
        neighbour across an edge, so pass 1 draws a pixel more on every side."""
        t = self._targets
        W, H = self._size
        if box is None:
            t.scene.scissor = t.resolved.scissor = (0, 0, W, H)
            t.noisy.scissor = (0, 0, *t.noisy_texels)
            return
        g = box.grown(2, W, H)
        t.scene.scissor = (g.col0, H - g.row1, g.col1 - g.col0, g.row1 - g.row0)
        t.resolved.scissor = (box.col0, H - box.row1, box.col1 - box.col0, box.row1 - box.row0)
        t.noisy.scissor = _texel_viewport(box, H)

    def _noisy_pass(
        self,
        T_o2_from_camera: FloatArray,
        items: list[RenderItem],
        noise: NoiseConfig,
        stream: tuple[int, int, int],
        box: PixelBox | None,
    ) -> np.ndarray:
        targets = self._targets
        program = self._noisy_program()
        seed, frame, camera = stream
        for name, value in (("frame", frame), ("camera", camera)):
            if not 0 <= value < 1 << 32:
                raise ScenarioError(f"noise: the {name} index {value} is outside 0 ... 2**32 - 1")
        mean, sigma = noise_moments(noise)
        _set(program, "key", philox_key(seed))
        _set(program, "stream", (frame, camera))
        _set(program, "noise_mean", mean)
        _set(program, "noise_sigma", sigma)
        if self._maps is None:
            self._draw(T_o2_from_camera, items)
            targets.grey.use(location=0)
        else:
            clean = self.render(T_o2_from_camera, items)
            targets.upload.write(np.ascontiguousarray(clean[::-1]).tobytes())
            targets.upload.use(location=0)
        _set(program, "grey_tex", 0)
        _set(program, "size", targets.out_size)
        targets.noisy.use()
        self._post_vao(program).render(moderngl.TRIANGLES, vertices=3)
        w, h = targets.out_size
        if box is None:
            raw = targets.noisy.read(components=4, dtype="u1")
            img = np.frombuffer(raw, dtype=np.uint8).reshape(h, 4 * targets.noisy_texels[0])
            return np.ascontiguousarray(img[::-1, :w])
        viewport = _texel_viewport(box, h)
        raw = targets.noisy.read(viewport=viewport, components=4, dtype="u1")
        part = np.frombuffer(raw, dtype=np.uint8).reshape(viewport[3], 4 * viewport[2])
        out = np.zeros((h, w), np.uint8)
        out[box.slices] = part[::-1, : box.col1 - box.col0]
        return out

    def _noisy_program(self) -> moderngl.Program:
        if self._post_noisy is None:
            self._post_noisy = self.ctx.program(
                vertex_shader=shaders.POST_VERTEX, fragment_shader=shaders.POST_NOISY_FRAGMENT
            )
        return self._post_noisy

    def _post_vao(self, program: moderngl.Program) -> moderngl.VertexArray:
        """A full-screen triangle (no vertex buffer) for ``program``."""
        if id(program) not in self._post_vaos:
            self._post_vaos[id(program)] = self.ctx.vertex_array(program, [])
        return self._post_vaos[id(program)]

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

    def render_state_noisy(
        self,
        state: SceneState,
        camera: str,
        noise: NoiseConfig,
        stream: tuple[int, int, int],
        region: PixelBox | None = None,
    ) -> np.ndarray:
        """``render_noisy`` of one of the scene's cameras."""
        items = [RenderItem(name, T) for name, T in state.bodies.items()]
        return self.render_noisy(state.cameras[camera], items, noise, stream, region)

    def release(self) -> None:
        self.ctx.release()
