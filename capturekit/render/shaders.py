"""GLSL sources of the renderer's passes (docs/rendering.md).

1. ``SCENE_*`` and ``STAR_*``: the scene, one sample per pixel (analytic anti-aliasing) or
   multisampled (``render.antialiasing = "msaa"``); beside the grey level each pixel gets
   the id of the planar face it sees (0: space), for pass 2.
2. ``EDGE_*``: every feature edge (``render.edges``) as a screen-space band 1 px either side;
   for each pixel the band covers, the exact fraction of the pixel's square beyond the edge
   (a box filter, the limit of infinitely many samples), kept only where the pixel and its
   neighbour across the edge see different faces, one of them the edge's.
3. ``POST_*``: each pixel mixed with its neighbours by those fractions, then either written
   as float grey levels (clean) or given the camera noise (Philox4x32-10 per pixel, the
   twin of ``core.camera.noise.philox4x32``) and quantized to 8 bits.
"""

from __future__ import annotations

SCENE_VERTEX = """
#version 330
uniform mat4 mvp;
uniform mat4 model;
in vec3 in_pos;
in vec3 in_normal;
in vec2 in_uv;
in float in_material;
in float in_face;
out vec3 v_world;
out vec3 v_normal;
out vec2 v_uv;
flat out int v_material;
flat out float v_face;
void main() {
    vec4 world = model * vec4(in_pos, 1.0);
    v_world = world.xyz;
    v_normal = mat3(model) * in_normal;
    v_uv = in_uv;
    v_material = int(in_material + 0.5);
    v_face = in_face;
    gl_Position = mvp * vec4(in_pos, 1.0);
}
"""

# The lamp's light, shared by the scene pass and the edges' face shades.
LAMP = """
// The chaser's lamp (render.lamp): a point source with a cone, 1/r² (docs/rendering.md).
uniform vec3 lamp_pos;
uniform vec3 lamp_dir;
uniform float lamp_irradiance;
uniform vec2 lamp_cone;  // cosines: full intensity within .x, none beyond .y
float lamp_light(vec3 n, vec3 x) {
    vec3 d = lamp_pos - x;
    float r2 = dot(d, d);
    vec3 l = d * inversesqrt(r2);
    float beam = smoothstep(lamp_cone.y, lamp_cone.x, dot(-l, lamp_dir));
    return lamp_irradiance * beam * max(dot(n, l), 0.0) / r2;
}
"""

SCENE_FRAGMENT = (
    """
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
"""
    + LAMP
    + """in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
flat in int v_material;
flat in float v_face;
layout(location = 0) out float grey;
layout(location = 1) out vec2 grey_face;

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
    if (lamp_irradiance > 0.0) light += lamp_light(n, v_world);
    grey = gain * a * light;
    grey_face = vec2(grey, v_face);
}
"""
)

# Stars are 1 px squares at infinity. Multisampled, a point of size 1 covers the samples
# inside it; analytic, a point of size 2 reaches every pixel the square overlaps and each
# takes the overlap's area (a box filter).
STAR_VERTEX = """
#version 330
uniform mat4 view_projection;
uniform vec2 viewport;
uniform float point_size;
in vec3 in_dir;
in float in_level;
out float v_level;
out vec2 v_centre;
void main() {
    v_level = in_level;
    vec4 p = view_projection * vec4(in_dir, 0.0);  // a point at infinity
    gl_Position = vec4(p.xy, p.w * 0.999999, p.w);
    v_centre = (p.xy / p.w * 0.5 + 0.5) * viewport;
    gl_PointSize = point_size;
}
"""

STAR_FRAGMENT = """
#version 330
uniform bool box_filter;
in float v_level;
in vec2 v_centre;
layout(location = 0) out float grey;
layout(location = 1) out vec2 grey_face;
void main() {
    float cover = 1.0;
    if (box_filter) {
        vec2 d = clamp(1.0 - abs(gl_FragCoord.xy - v_centre), 0.0, 1.0);
        cover = d.x * d.y;
    }
    grey = v_level * cover;
    grey_face = vec2(grey, 0.0);
}
"""

# Lambertian shading of a face with outward normal n at x, as the scene pass lights it.
_SHADE = (
    """
uniform vec3 eye;
uniform vec3 sun;
uniform float sun_irradiance;
uniform float ambient;
uniform float gain;
uniform float albedo[8];
"""
    + LAMP
    + """float shade(vec3 n, float material, vec3 x) {
    vec3 m = normalize(n);
    if (dot(m, eye - x) < 0.0) m = -m;
    float light = ambient + sun_irradiance * max(dot(m, sun), 0.0);
    if (lamp_irradiance > 0.0) light += lamp_light(m, x);
    return gain * albedo[int(material + 0.5)] * light;
}
"""
)

EDGE_VERTEX = """
#version 330
uniform mat4 mvp;
uniform mat4 model;
in vec3 in_pos;
in vec2 in_faces;
in float in_solid;
in vec3 in_normal_a;
in vec3 in_normal_b;
in vec3 in_inner_a;
in vec3 in_inner_b;
in vec2 in_materials;
out vec3 v_world;
out vec2 v_faces;
out float v_solid;
out vec3 v_normal_a;
out vec3 v_normal_b;
out vec4 v_inner_a;
out vec4 v_inner_b;
out vec2 v_materials;
void main() {
    v_world = (model * vec4(in_pos, 1.0)).xyz;
    v_faces = in_faces;
    v_solid = in_solid;
    v_normal_a = mat3(model) * in_normal_a;
    v_normal_b = mat3(model) * in_normal_b;
    v_inner_a = mvp * vec4(in_inner_a, 1.0);
    v_inner_b = mvp * vec4(in_inner_b, 1.0);
    v_materials = in_materials;
    gl_Position = mvp * vec4(in_pos, 1.0);
}
"""

# Per edge: its kind (crease: both faces towards the eye; silhouette: one, or an open
# surface's boundary), on which side of its image each face lies, and the faces' shades.
EDGE_GEOMETRY = (
    """
#version 330
layout(lines) in;
layout(triangle_strip, max_vertices = 4) out;
uniform vec2 viewport;
in vec3 v_world[];
in vec2 v_faces[];
in float v_solid[];
in vec3 v_normal_a[];
in vec3 v_normal_b[];
in vec4 v_inner_a[];
in vec4 v_inner_b[];
in vec2 v_materials[];
flat out vec2 g_a;
flat out vec2 g_b;
flat out vec2 g_faces;   // crease: the two faces; silhouette: the face, twice
flat out vec2 g_sides;   // the side (+1: along the band's normal, -1) of each
flat out vec2 g_shades;
flat out float g_solid;
flat out float g_crease;
"""
    + _SHADE
    + """
vec4 at_window(vec2 w) { return vec4(w / viewport * 2.0 - 1.0, 0.0, 1.0); }
vec2 window(vec4 c) { return (c.xy / c.w * 0.5 + 0.5) * viewport; }

void emit(vec2 a, vec2 b, vec2 faces, vec2 sides, vec2 shades, float crease, vec2 off) {
    g_a = a; g_b = b; g_faces = faces; g_sides = sides; g_shades = shades;
    g_solid = v_solid[0]; g_crease = crease;
    gl_Position = at_window(a + off); EmitVertex();
}

void main() {
    bool open = v_faces[0].x == v_faces[0].y;
    vec3 x = 0.5 * (v_world[0] + v_world[1]);
    bool front_a = open || dot(v_normal_a[0], eye - x) > 0.0;
    bool front_b = open || dot(v_normal_b[0], eye - x) > 0.0;
    if (!front_a && !front_b) return;  // a back edge of a closed solid
    vec4 c0 = gl_in[0].gl_Position;
    vec4 c1 = gl_in[1].gl_Position;
    float d0 = c0.z + c0.w;  // distances to the near plane, positive in front
    float d1 = c1.z + c1.w;
    if (d0 <= 0.0 && d1 <= 0.0) return;
    if (d0 <= 0.0) c0 = mix(c0, c1, (1e-6 - d0) / (d1 - d0));
    if (d1 <= 0.0) c1 = mix(c1, c0, (1e-6 - d1) / (d0 - d1));
    vec2 a = window(c0);
    vec2 b = window(c1);
    float len = length(b - a);
    if (len < 1e-6) return;
    vec2 n = vec2(a.y - b.y, b.x - a.x) / len;  // unit normal; the band reaches 1 px
    float side_a = v_inner_a[0].w > 0.0 && dot(window(v_inner_a[0]) - a, n) < 0.0 ? -1.0 : 1.0;
    float side_b = v_inner_b[0].w > 0.0 && dot(window(v_inner_b[0]) - a, n) < 0.0 ? -1.0 : 1.0;
    float shade_a = shade(v_normal_a[0], v_materials[0].x, x);
    float shade_b = shade(v_normal_b[0], v_materials[0].y, x);
    vec2 faces = v_faces[0], sides = vec2(side_a, side_b), shades = vec2(shade_a, shade_b);
    float crease = 1.0;
    if (open || !(front_a && front_b)) {  // a silhouette: the front face's side, and behind
        crease = 0.0;
        if (!front_a) { faces = faces.yy; sides = sides.yy; shades = shades.yy; }
        else { faces = faces.xx; sides = sides.xx; shades = shades.xx; }
    } else if (side_a == side_b) {
        return;  // both faces towards the eye on one side: edge-on, nothing to blend
    }
    emit(a, b, faces, sides, shades, crease, -n);
    emit(a, b, faces, sides, shades, crease, n);
    emit(a, b, faces, sides, shades, crease, b - a - n);
    emit(a, b, faces, sides, shades, crease, b - a + n);
    EndPrimitive();
}
"""
)

EDGE_FRAGMENT = """
#version 330
uniform sampler2D grey_face_tex;
uniform ivec2 size;
flat in vec2 g_a;
flat in vec2 g_b;
flat in vec2 g_faces;
flat in vec2 g_sides;
flat in vec2 g_shades;
flat in float g_solid;
flat in float g_crease;
out float delta;  // added to the pixel's grey level

// Area of the unit square beyond a line at distance t >= 0 from its centre, the line's
// unit normal having absolute components nx, ny: the tail of the sum of two uniforms.
float area_beyond(float t, float nx, float ny) {
    float u = 0.5 * max(nx, ny);
    float v = 0.5 * min(nx, ny);
    if (t >= u + v) return 0.0;
    if (t >= u - v) return (u + v - t) * (u + v - t) / (8.0 * u * v);
    return 0.5 - t / (2.0 * u);
}

float solid_of(float id) { return floor(id / 65536.0); }

void main() {
    vec2 p = gl_FragCoord.xy;
    vec2 d = normalize(g_b - g_a);
    vec2 n = vec2(-d.y, d.x);
    float s = dot(p - g_a, n);  // the pixel centre's signed distance to the edge
    float beyond = area_beyond(abs(s), abs(n.x), abs(n.y));
    if (beyond <= 0.0) discard;
    ivec2 ip = ivec2(p);
    vec2 gp = texelFetch(grey_face_tex, ip, 0).rg;
    // The pixel's side of the edge: its face's where it sees one of the edge's faces (the
    // rasterizer decides a centre on the edge itself), else the geometry's.
    float side_p = s > 0.0 ? 1.0 : -1.0;
    if (gp.y == g_faces.x) side_p = g_sides.x;
    else if (gp.y == g_faces.y) side_p = g_sides.y;
    else if (abs(s) < 1.0 / 64.0 && g_crease < 0.5 && solid_of(gp.y) != g_solid)
        side_p = -g_sides.x;  // on a silhouette, seeing what lies behind it
    float c = side_p * s > 0.0 ? beyond : 1.0 - beyond;
    vec2 towards = -side_p * n;
    ivec2 step = abs(n.x) >= abs(n.y) ? ivec2(towards.x > 0.0 ? 1 : -1, 0)
                                      : ivec2(0, towards.y > 0.0 ? 1 : -1);
    ivec2 iq = ip + step;  // the neighbour across the edge
    if (any(lessThan(iq, ivec2(0))) || any(greaterThanEqual(iq, size))) discard;
    vec2 gq = texelFetch(grey_face_tex, iq, 0).rg;
    if (gp.y == gq.y) discard;  // one face on both sides: no edge here
    // Neither pixel on the edge's solid: the edge is hidden here.
    if (solid_of(gp.y) != g_solid && solid_of(gq.y) != g_solid) discard;
    // The grey level on each side of the edge, next to it: a face's own pixel where that
    // pixel sees it, else its shade (a face narrower than a pixel), or what lies behind a
    // silhouette.
    float near, far;
    if (g_crease > 0.5) {
        bool a_near = g_sides.x == side_p;
        float face_near = a_near ? g_faces.x : g_faces.y;
        float face_far = a_near ? g_faces.y : g_faces.x;
        near = gp.y == face_near ? gp.x : (a_near ? g_shades.x : g_shades.y);
        far = gq.y == face_far ? gq.x : (a_near ? g_shades.y : g_shades.x);
    } else if (g_sides.x == side_p) {
        near = gp.y == g_faces.x ? gp.x : g_shades.x;
        far = gq.x;
    } else {
        near = gp.x;
        far = gq.y == g_faces.x ? gq.x : g_shades.x;
    }
    delta = c * (far - near);
}
"""

POST_VERTEX = """
#version 330
void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
"""

# Philox4x32-10 (Salmon et al., SC 2011), the Random123 constants; the same function as
# core.camera.noise.philox4x32 (known-answer tests in tests/render/test_noise.py).
PHILOX = """
uvec4 philox4x32(uvec4 ctr, uvec2 key) {
    for (int i = 0; i < 10; ++i) {
        uint hi0, lo0, hi1, lo1;
        umulExtended(0xD2511F53u, ctr.x, hi0, lo0);
        umulExtended(0xCD9E8D57u, ctr.z, hi1, lo1);
        ctr = uvec4(hi1 ^ ctr.y ^ key.x, lo1, hi0 ^ ctr.w ^ key.y, lo0);
        key += uvec2(0x9E3779B9u, 0xBB67AE85u);
    }
    return ctr;
}
"""

# Four pixels per fragment (columns 4k ... 4k + 3 of a row): one Philox call at counter
# (k, row, frame, camera) gives two Box-Muller pairs on the top 24 bits of its words (u1 in
# (0, 1], so the log is finite; tails to 5.9 sigma), r cos and r sin of each, in float32
# as in numpy's twin; written as the 4 bytes of an RGBA8UI texel, i.e. the image's row.
POST_NOISY_FRAGMENT = (
    "#version 400\n"
    + PHILOX
    + """
uniform sampler2D grey_tex;
uniform ivec2 size;     // the image's
uniform uvec2 key;      // the scenario seed's low and high 32 bits
uniform uvec2 stream;   // frame index, camera index
uniform float noise_mean;
uniform float noise_sigma;
out uvec4 level;

uint quantized(float z, ivec2 p) {
    precise float v = noise_sigma * z;  // numpy's order, unfused: (sigma z + mean) + clean
    v = v + noise_mean;
    v = v + texelFetch(grey_tex, min(p, size - 1), 0).r;
    return uint(clamp(roundEven(v), 0.0, 255.0));
}

void main() {
    ivec2 f = ivec2(gl_FragCoord.xy);
    uint row = uint(size.y - 1 - f.y);  // image rows from the top
    uvec4 r = philox4x32(uvec4(uint(f.x), row, stream.x, stream.y), key);
    vec4 u = vec4(r >> 8u) * (1.0 / 16777216.0);
    float r0 = sqrt(-2.0 * log(u.x + 0.5 / 16777216.0));
    float r1 = sqrt(-2.0 * log(u.z + 0.5 / 16777216.0));
    float a0 = 6.2831855 * u.y;
    float a1 = 6.2831855 * u.w;
    int x = 4 * f.x;
    level = uvec4(
        quantized(r0 * cos(a0), ivec2(x, f.y)),
        quantized(r0 * sin(a0), ivec2(x + 1, f.y)),
        quantized(r1 * cos(a1), ivec2(x + 2, f.y)),
        quantized(r1 * sin(a1), ivec2(x + 3, f.y)));
}
"""
)
