"""Momentum bookkeeping of the simulation loop on plain floats: spatial momenta, the
manifold projection of the root twist, external impulses, and FreeJoint frames
(``sim.engine``'s module docstring gives the reason)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.gnc.control import RigidState
from capturekit.core.spatial.frames import (
    FloatArray,
    Mat3,
    Vec3,
    cross3,
    cross_vec3,
    mat3_from_rotvec,
    mat3_t_vec,
    mat3_vec,
)


def spatial_momentum_about_origin(
    M: FloatArray, dq: FloatArray, root_position: FloatArray
) -> FloatArray:
    """[L about Σ_O2's origin; P] of a skeleton from its root rows of M·q̇."""
    g = M[:6] @ dq  # [L about the root origin; P], world axes
    return np.concatenate([g[:3] + cross3(root_position, g[3:]), g[3:]])


def project_root_twist(
    M: FloatArray, dq: FloatArray, root_position: Sequence[float], h_world: Sequence[float]
) -> FloatArray:
    """Root twist changed so that the skeleton's momentum about the origin is ``h_world``.

    Solves M[:6, :6] Δ = e for the root twist change Δ, e the momentum residual about the
    root origin. M[:6, :6] is the locked system's spatial inertia about the root origin,

        [[I_o, m[r]×], [m[r]×ᵀ, m·1]],   r = CM − root origin,  I_o = I_c − m[r]×²,

    whose inverse is closed-form: Δω = I_c⁻¹ (e_L − r × e_P), Δv = e_P / m + r × Δω. That
    needs one symmetric 3×3 inverse (cofactors, on plain floats) instead of a 6×6 LU, and is
    the same solve: ~3 µs a call against ~9 µs for np.linalg.solve and its array plumbing.
    """
    g0, g1, g2, g3, g4, g5 = (M[:6] @ dq).tolist()  # [L about the root origin; P], world axes
    # I_o, and the first moment c = m·r from the top-right block m[r]×.
    rows = M[:3, :6].tolist()
    (i00, i01, i02, _, _, cy), (_, i11, i12, cz, _, _), (_, _, i22, _, cx, _) = rows
    m = M.item(3, 3)  # a Python float: numpy scalars cost ~5× a float's arithmetic
    px, py, pz = root_position
    hlx, hly, hlz, hpx, hpy, hpz = h_world
    # Residual e = [h_L − p × h_P (about the root origin); h_P] − g.
    ex = hpx - g3
    ey = hpy - g4
    ez = hpz - g5
    bx = hlx - (py * hpz - pz * hpy) - g0 - (cy * ez - cz * ey) / m
    by = hly - (pz * hpx - px * hpz) - g1 - (cz * ex - cx * ez) / m
    bz = hlz - (px * hpy - py * hpx) - g2 - (cx * ey - cy * ex) / m
    # I_c = I_o − ((c·c)·1 − c cᵀ) / m, the locked inertia about the CM.
    a00 = i00 - (cy * cy + cz * cz) / m
    a11 = i11 - (cx * cx + cz * cz) / m
    a22 = i22 - (cx * cx + cy * cy) / m
    a01 = i01 + cx * cy / m
    a02 = i02 + cx * cz / m
    a12 = i12 + cy * cz / m
    k00 = a11 * a22 - a12 * a12
    k01 = a02 * a12 - a01 * a22
    k02 = a01 * a12 - a02 * a11
    k11 = a00 * a22 - a02 * a02
    k12 = a01 * a02 - a00 * a12
    k22 = a00 * a11 - a01 * a01
    det = a00 * k00 + a01 * k01 + a02 * k02
    wx = (k00 * bx + k01 * by + k02 * bz) / det
    wy = (k01 * bx + k11 * by + k12 * bz) / det
    wz = (k02 * bx + k12 * by + k22 * bz) / det
    d = dq.tolist()
    d[0] += wx
    d[1] += wy
    d[2] += wz
    d[3] += (ex + cy * wz - cz * wy) / m
    d[4] += (ey + cz * wx - cx * wz) / m
    d[5] += (ez + cx * wy - cy * wx) / m
    return np.array(d)


def project_rigid_body(
    R_o2_from_base: Mat3,
    inertia_body_inv: Mat3,
    mass: float,
    position: Sequence[float],
    h_world: Sequence[float],
) -> list[float]:
    """Twist of a single rigid body (origin at its CM) with momentum ``h_world``."""
    hl = h_world[:3]
    hp = h_world[3:]
    p_x_hp = cross_vec3(position, hp)
    L_cm = (hl[0] - p_x_hp[0], hl[1] - p_x_hp[1], hl[2] - p_x_hp[2])
    omega = mat3_vec(R_o2_from_base, mat3_vec(inertia_body_inv, mat3_t_vec(R_o2_from_base, L_cm)))
    return [*omega, hp[0] / mass, hp[1] / mass, hp[2] / mass]


def free_joint_rotation(rotvec: Sequence[float]) -> Mat3:
    """The body rotation DART derives from FreeJoint positions (``math::expMapRot``).

    Replaces ``getWorldTransform().rotation()`` in the loop (~3 µs a call, twice a step).
    Below θ = 1e-3 DART uses I + [r]× + ½[r]×², off the exact map by up to θ³/6 ≈ 2e-10;
    that branch is kept so that the loop sees the same frames as DART's bodies.
    """
    x, y, z = rotvec
    if x * x + y * y + z * z >= 1e-6:  # θ ≥ 1e-3: Rodrigues, as DART (to rounding)
        return mat3_from_rotvec(rotvec)
    hx, hy, hz = 0.5 * x, 0.5 * y, 0.5 * z
    xy, xz, yz = hx * y, hx * z, hy * z
    return (
        1.0 - hy * y - hz * z, xy - z, xz + y,
        xy + z, 1.0 - hx * x - hz * z, yz - x,
        xz - y, yz + x, 1.0 - hx * x - hy * y,
    )  # fmt: skip


def rigid_state(
    positions: FloatArray, velocities: FloatArray, R_o2_from_body: FloatArray | None = None
) -> RigidState:
    """State of a FreeJoint body; its rotation from the positions unless given."""
    if R_o2_from_body is None:
        R_o2_from_body = Rotation.from_rotvec(positions[:3]).as_matrix()
    return RigidState(
        R_o2_from_body=R_o2_from_body,
        position_xyz=positions[3:6].copy(),
        velocity_xyz=velocities[3:6].copy(),
        omega_xyz=velocities[:3].copy(),
    )


def add_impulse(
    h: list[float], dt: float, torque: Vec3, force: Vec3, position: Sequence[float]
) -> list[float]:
    """h + dt·[τ + p × f; f]: a wrench (τ about p, f) over dt, as momentum about the origin."""
    px, py, pz = position
    fx, fy, fz = force
    return [
        h[0] + dt * (torque[0] + (py * fz - pz * fy)),
        h[1] + dt * (torque[1] + (pz * fx - px * fz)),
        h[2] + dt * (torque[2] + (px * fy - py * fx)),
        h[3] + dt * fx,
        h[4] + dt * fy,
        h[5] + dt * fz,
    ]
