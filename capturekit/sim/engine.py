"""The simulation loop: DART dynamics, orbital forces, controllers, momentum bookkeeping.

DART's world frame is Σ_O2, the target's orbital frame. Its FreeJoint (dartpy ≥ 6.10)
uses world-frame coordinates: velocities [ω; v] of the body origin and forces [τ; f]
about it, in Σ_O2 axes. Both body frames have their origin at the CM.

Momentum. DART integrates with semi-implicit Euler, which lets the momentum of a
free-floating multibody drift by O(h) (measured: 3e-3 relative over 10 s at 5 ms). The
physics of a free-floating robot is that momentum changes only by external impulses, so
each step the loop integrates the external wrench exactly into the momentum and projects
the root twist onto it (a manifold projection; only the base's 6 DOF change, by O(h)).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from capturekit.core.config.scenario import OrbitModel, Scenario
from capturekit.core.dynamics.orbit import cw_acceleration_xyz
from capturekit.core.gnc.control import (
    ApproachController,
    ChaserController,
    JointHold,
    Navigator,
    NavState,
    RigidState,
    StraightLineGuidance,
    TargetController,
    TruthNavigator,
    relative_state,
)
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.spatial.frames import (
    FloatArray,
    Mat3,
    Vec3,
    cross3,
    cross_vec3,
    invert_transform,
    mat3_array,
    mat3_from_rotvec,
    mat3_t_vec,
    mat3_tuple,
    mat3_vec,
    quat_wxyz_from_rotation,
    rotation_from_euler_zyx_deg,
    transform,
)
from capturekit.core.spatial.geometry import target_support_frames
from capturekit.errors import ScenarioError
from capturekit.sim.models import Models, build_models, free_joint_positions

log = logging.getLogger(__name__)

ProgressCallback = Callable[[int, int], None]


class Sampler(Protocol):
    """A sensor sampled from the truth at its own rate (e.g. the cameras in the loop).

    ``sample`` gets the DART positions of both skeletons (root rotation vector, root
    position, then the joints) before the GNC instant at the same step.
    """

    rate_hz: float

    def sample(self, time_s: float, chaser_q: FloatArray, target_q: FloatArray) -> None: ...


class ArmServo(Protocol):
    """The arm's controller in the loop (``sim.arm_control.ArmController``)."""

    def on_nav(self, nav: NavState) -> None:
        """Each GNC step's navigation state."""
        ...

    def torques(self, time_s: float, q: FloatArray, dq: FloatArray) -> FloatArray:
        """Joint torques (6,) from the chaser's 12 positions and velocities."""
        ...

    def base_feedforward(self) -> tuple[FloatArray, FloatArray]:
        """(force, torque) to add to the base command, base axes."""
        ...


class StepMonitor(Protocol):
    """Called after every DART step (``sim.contacts.ContactMonitor``)."""

    def after_step(self, time_s: float) -> None: ...


STREAM_BLOCK_ROWS = 32_768
"""Rows per block of ``Simulator.run_streamed`` (one Parquet row group each): 164 s at
200 Hz, so the paper's 75 s run is one block, as ``run`` writes it."""


@dataclass(frozen=True)
class StreamedRun:
    """What ``Simulator.run_streamed`` returns: the truth went to its sink."""

    wall_time_s: float
    steps: int
    end_time_s: float

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.end_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


@dataclass(frozen=True)
class SimulationResult:
    truth: TruthTrajectory
    wall_time_s: float
    steps: int

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        span = float(self.truth.time_s[-1] - self.truth.time_s[0])
        return span / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def _spatial_momentum_about_origin(
    M: FloatArray, dq: FloatArray, root_position: FloatArray
) -> FloatArray:
    """[L about Σ_O2's origin; P] of a skeleton from its root rows of M·q̇."""
    g = M[:6] @ dq  # [L about the root origin; P], world axes
    return np.concatenate([g[:3] + cross3(root_position, g[3:]), g[3:]])


def _project_root_twist(
    M: FloatArray, dq: FloatArray, root_position: Sequence[float], h_world: Sequence[float]
) -> FloatArray:
    """Root twist changed so that the skeleton's momentum about the origin is ``h_world``.

    Solves M[:6, :6] Δ = e for the root twist change Δ, e the momentum residual about the
    root origin. M[:6, :6] is the locked system's spatial inertia about the root origin,

        [[I_o, m[r]×], [m[r]×ᵀ, m·1]],   r = CM − root origin,  I_o = I_c − m[r]×²,

    whose inverse is closed-form: Δω = I_c⁻¹ (e_L − r × e_P), Δv = e_P / m + r × Δω. That
    needs one symmetric 3×3 inverse (cofactors, on plain floats) instead of a 6×6 LU, and is
    the same solve: ~5 µs a call against ~9 µs for np.linalg.solve and its array plumbing.
    """
    g = (M[:6] @ dq).tolist()  # [L about the root origin; P], world axes
    # I_o, and the first moment c = m·r from the top-right block m[r]×.
    rows = M[:3, :6].tolist()
    (i00, i01, i02, _, _, cy), (_, i11, i12, cz, _, _), (_, _, i22, _, cx, _) = rows
    m = M[3, 3]
    px, py, pz = root_position
    hlx, hly, hlz, hpx, hpy, hpz = h_world
    # Residual e = [h_L − p × h_P (about the root origin); h_P] − g.
    ex = hpx - g[3]
    ey = hpy - g[4]
    ez = hpz - g[5]
    bx = hlx - (py * hpz - pz * hpy) - g[0] - (cy * ez - cz * ey) / m
    by = hly - (pz * hpx - px * hpz) - g[1] - (cz * ex - cx * ez) / m
    bz = hlz - (px * hpy - py * hpx) - g[2] - (cx * ey - cy * ex) / m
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
    out = dq.copy()
    d = out[:6].tolist()
    out[:6] = (
        d[0] + wx,
        d[1] + wy,
        d[2] + wz,
        d[3] + (ex + cy * wz - cz * wy) / m,
        d[4] + (ey + cz * wx - cx * wz) / m,
        d[5] + (ez + cx * wy - cy * wx) / m,
    )
    return out


def _project_rigid_body(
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


def _free_joint_rotation(rotvec: Sequence[float]) -> Mat3:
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


def _rigid_state(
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


def _add_impulse(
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


BYTES_PER_STEP = 6_100
"""Peak memory per control step of a simulation: the run log, the truth table and its
writers. Measured: ``/usr/bin/time -v capturekit simulate`` at 200 Hz, 20 s against 80 s,
235 MB against 308 MB of peak RSS, 73 MB for 12,000 steps."""
MEMORY_SHARE = 0.8
"""The share of the machine's available memory one simulation may plan to use."""


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (Linux), or None where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_resources(n_steps: int, available: int | None = None) -> None:
    """ScenarioError before any work where ``n_steps`` control steps would need more
    memory than the machine has available (each key is in range, their product is not)."""
    available = available_memory_bytes() if available is None else available
    need = n_steps * BYTES_PER_STEP
    if available is not None and need > MEMORY_SHARE * available:
        raise ScenarioError(
            f"simulation.duration_s × simulation.control_rate_hz: {n_steps:,} control steps "
            f"need about {need / 1e9:.1f} GB, more than {MEMORY_SHARE:.0%} of the "
            f"{available / 1e9:.1f} GB available; shorten the run or lower the rate"
        )


@dataclass
class _RunLog:
    """The hot loop's per-row logs (lists, appended to in place), stacked once at the end."""

    qc: list[FloatArray] = field(default_factory=list)
    dqc: list[FloatArray] = field(default_factory=list)
    qt: list[list[float]] = field(default_factory=list)
    dqt: list[list[float]] = field(default_factory=list)
    link6: list[FloatArray] = field(default_factory=list)
    hc: list[list[float]] = field(default_factory=list)
    ht: list[list[float]] = field(default_factory=list)
    cmd: list[tuple[float, ...]] = field(default_factory=list)  # base f, τ (body); joints; target

    def take(self, final: bool) -> tuple[FloatArray, ...]:
        """The rows logged so far as ``stacked`` gives them, and the logs emptied: every
        row has its command, but for the run's last row (``final``), whose command is zero."""
        n_cmd = len(self.cmd)
        out = self.stacked(n_cmd) if final else self._stacked_rows(n_cmd)
        for rows in (self.qc, self.dqc, self.qt, self.dqt, self.link6, self.hc, self.ht):
            rows.clear()
        self.cmd.clear()
        return out

    def _stacked_rows(self, n: int) -> tuple[FloatArray, ...]:
        return (
            np.array(self.qc, dtype=float),
            np.array(self.dqc, dtype=float),
            np.array(self.qt, dtype=float),
            np.array(self.dqt, dtype=float),
            np.array(self.link6, dtype=float),
            np.array(self.hc, dtype=float) + np.array(self.ht, dtype=float),
            np.asarray(self.cmd, dtype=float).reshape(n, 15),
        )

    def stacked(self, n_steps: int) -> tuple[FloatArray, ...]:
        """(qc, dqc, qt, dqt, link6, total momentum, commands) as arrays of n_steps + 1 rows
        (the commands' last row, after the last step, is zero)."""
        cmd_rows = np.zeros((n_steps + 1, 6 + 6 + 3))
        cmd_rows[:n_steps] = np.asarray(self.cmd, dtype=float).reshape(n_steps, 15)
        return (
            np.array(self.qc, dtype=float),
            np.array(self.dqc, dtype=float),
            np.array(self.qt, dtype=float),
            np.array(self.dqt, dtype=float),
            np.array(self.link6, dtype=float),
            np.array(self.hc, dtype=float) + np.array(self.ht, dtype=float),
            cmd_rows,
        )


class Simulator:
    """One mission run: models, initial state, controllers and the stepping loop.

    ``navigator`` and ``controller`` default to ideal feedback and the straight-line
    approach; the closed-loop stage passes its own. ``arm_controller`` and
    ``contact_monitor`` (each built from the models by the given factory, or set as
    attributes before ``run``) replace the fixed ``JointHold`` of the arm and watch every
    DART step; without them the loop is what it was.
    """

    def __init__(
        self,
        scenario: Scenario,
        navigator: Navigator | None = None,
        controller: ChaserController | None = None,
        samplers: Sequence[Sampler] = (),
        arm_controller: Callable[[Models], ArmServo] | None = None,
        contact_monitor: Callable[[Models], StepMonitor] | None = None,
    ):
        self.scenario = scenario
        self.samplers = list(samplers)
        self.models: Models = build_models(scenario)
        self._set_initial_state()
        m = self.models
        frames = target_support_frames(scenario.target)
        self.T_target_from_r2 = frames.T_points_from_r2
        self.T_target_from_cap = frames.T_points_from_cap
        self.T_base_from_r1 = m.arm.T_base_from_r1
        self.T_link6_from_ee = m.arm.T_link6_from_ee
        M = m.chaser.getMassMatrix()
        R_b = Rotation.from_rotvec(m.chaser.getPositions()[:3]).as_matrix()
        self.chaser_mass_kg = float(m.chaser.getMass())
        # Locked inertia of the whole chaser about the base CM, base axes.
        self.chaser_inertia_base = R_b.T @ M[:3, :3] @ R_b
        self.navigator: Navigator = navigator or TruthNavigator(
            self.T_base_from_r1, self.T_target_from_r2
        )
        if controller is None:
            base_state, target_state = self.states()
            nav0 = relative_state(
                base_state, target_state, self.T_base_from_r1, self.T_target_from_r2
            )
            guidance = StraightLineGuidance(nav0.T_r1_from_r2, scenario.approach)
            controller = ApproachController(
                guidance, scenario.approach, self.chaser_mass_kg, self.chaser_inertia_base
            )
            log.info(
                "approach: %.3f m in %.2f s (straight line in Σ_R2)",
                guidance.distance_m,
                guidance.duration_s,
            )
        self.controller: ChaserController = controller
        self.joint_hold = JointHold(scenario.chaser.arm, np.diag(M)[6:])
        self.contact_monitor: StepMonitor | None = (
            contact_monitor(m) if contact_monitor is not None else None
        )
        self.arm_controller: ArmServo | None = (
            arm_controller(m) if arm_controller is not None else None
        )
        target_I = m.target_body.getInertia().getMoment()
        self.target_controller = TargetController(scenario.target, target_I)

    def _set_initial_state(self) -> None:
        sc, m = self.scenario, self.models
        ci, ti = sc.chaser.initial, sc.target.initial
        q = np.zeros(12)
        q[:6] = free_joint_positions(
            transform(rotation_from_euler_zyx_deg(ci.attitude_deg).as_matrix(), ci.position)
        )
        q[6:] = np.radians(sc.chaser.arm.initial_joint_angles_deg)
        m.chaser.setPositions(q)
        omega = np.radians(ci.rate_deg_s)
        # Eq. 45 gives the velocity of the chaser's CM: the base moves so that, with the arm
        # rigid and the base turning at ω, the system CM has that velocity.
        com_offset = m.chaser.getCOM() - np.asarray(ci.position, dtype=float)
        dq = np.zeros(12)
        dq[:3] = omega
        dq[3:6] = np.asarray(ci.velocity, dtype=float) - cross3(omega, com_offset)
        m.chaser.setVelocities(dq)
        m.target.setPositions(
            free_joint_positions(
                transform(rotation_from_euler_zyx_deg(ti.attitude_deg).as_matrix(), ti.position)
            )
        )
        m.target.setVelocities(np.concatenate([np.radians(ti.rate_deg_s), ti.velocity]))

    def states(self) -> tuple[RigidState, RigidState]:
        """Current truth of the base and the target."""
        m = self.models
        return (
            _rigid_state(m.chaser.getPositions(), m.chaser.getVelocities()),
            _rigid_state(m.target.getPositions(), m.target.getVelocities()),
        )

    def run(self, progress: ProgressCallback | None = None) -> SimulationResult:
        """Step to the scenario's duration; one truth row per control step."""
        sim = self.scenario.simulation
        n_steps = round(sim.duration_s * sim.control_rate_hz)
        check_resources(n_steps)
        samplers = self._samplers_by_period()
        log = _RunLog()
        wall = self._hot_loop(n_steps, samplers, log, progress)
        if progress is not None:
            progress(n_steps, n_steps)
        dt_ctrl = 1.0 / sim.control_rate_hz
        t = np.arange(n_steps + 1, dtype=float) * dt_ctrl
        truth = self._truth(t, *log.stacked(n_steps))
        return SimulationResult(truth=truth, wall_time_s=wall, steps=n_steps)

    def run_streamed(
        self,
        sink: Callable[[TruthTrajectory], None],
        progress: ProgressCallback | None = None,
        block_rows: int = STREAM_BLOCK_ROWS,
    ) -> StreamedRun:
        """``run``, with the truth handed to ``sink`` in blocks of about ``block_rows``
        rows as it is simulated (the same rows as ``run``'s truth, in order): memory stays
        flat in the mission's length."""
        sim = self.scenario.simulation
        n_steps = round(sim.duration_s * sim.control_rate_hz)
        check_resources(min(n_steps, block_rows))
        dt_ctrl = 1.0 / sim.control_rate_hz
        first_row = [0]

        def flush(log: _RunLog, final: bool) -> None:
            arrays = log.take(final)
            rows = arrays[0].shape[0]
            t = np.arange(first_row[0], first_row[0] + rows, dtype=float) * dt_ctrl
            sink(self._truth(t, *arrays))
            first_row[0] += rows

        log = _RunLog()
        wall = self._hot_loop(n_steps, self._samplers_by_period(), log, progress, flush, block_rows)
        flush(log, True)
        if progress is not None:
            progress(n_steps, n_steps)
        return StreamedRun(wall_time_s=wall, steps=n_steps, end_time_s=n_steps * dt_ctrl)

    def _samplers_by_period(self) -> list[tuple[int, Sampler]]:
        """Each sampler with its period in control steps (its rate must divide the control
        rate)."""
        sim = self.scenario.simulation
        samplers: list[tuple[int, Sampler]] = []
        for sampler in self.samplers:
            per = sim.control_rate_hz / sampler.rate_hz
            if abs(per - round(per)) > 1e-9 or round(per) < 1:
                raise ScenarioError(
                    f"vision.rate_hz: expected a divisor of simulation.control_rate_hz "
                    f"({sim.control_rate_hz}), got {sampler.rate_hz}"
                )
            samplers.append((round(per), sampler))
        return samplers

    def _hot_loop(
        self,
        n_steps: int,
        samplers: list[tuple[int, Sampler]],
        log: _RunLog,
        progress: ProgressCallback | None,
        flush: Callable[[_RunLog, bool], None] | None = None,
        block_rows: int = 0,
    ) -> float:
        """The hot loop: every control step of the run, logged into ``log``; returns the
        loop's wall time (s).

        The one long function of the simulator, on purpose: it runs once per control step
        (~10⁵ times a run), so its per-step work stays inline and on plain Python floats
        (``*_l`` lists, ``Vec3`` tuples): a step handles dozens of 3- and 6-vectors, and
        numpy's ~1 µs dispatch per operation on them cost more than DART's step. DART's
        bound methods are looked up once before the loop; rows go into lists.
        """
        sc, m = self.scenario, self.models
        sim = sc.simulation
        n_rows = n_steps + 1
        dt_ctrl = 1.0 / sim.control_rate_hz
        dt = m.world.getTimeStep()
        substeps = sim.physics_substeps
        gnc_every = max(1, round(sim.control_rate_hz / sc.approach.gnc_rate_hz))
        tgt_every = max(1, round(sim.control_rate_hz / sc.target.control_rate_hz))
        n_orbit = sc.orbit.mean_motion_rad_s if sc.orbit.model is OrbitModel.CW else 0.0
        chaser, target = m.chaser, m.target
        m_chaser, m_target = self.chaser_mass_kg, float(target.getMass())
        target_I_inv = mat3_tuple(np.linalg.inv(m.target_body.getInertia().getMoment()))
        # Bound methods, looked up once: the loop calls them ~10 times a step.
        world_step = m.world.step
        chaser_q, chaser_dq, chaser_M = (
            chaser.getPositions,
            chaser.getVelocities,
            chaser.getMassMatrix,
        )
        chaser_com, chaser_com_v = chaser.getCOM, chaser.getCOMLinearVelocity
        target_q = target.getPositions
        set_chaser_f, set_target_f = chaser.setForces, target.setForces
        set_chaser_dq, set_target_dq = chaser.setVelocities, target.setVelocities
        link6_transform = m.links[5].getTransform  # = getWorldTransform, at half the cost
        project_root_twist = _project_root_twist  # the module's, so tests can replace it
        joint_torques = self.joint_hold.torques
        arm, monitor = self.arm_controller, self.contact_monitor
        last_contacts = m.world.getLastCollisionResult
        n_constraints = m.world.getConstraintSolver().getNumConstraints
        max_f, max_t = sc.approach.max_force, sc.approach.max_torque

        log_qc, log_dqc, log_qt, log_dqt = log.qc, log.dqc, log.qt, log.dqt
        log_link6, log_hc, log_ht, log_cmd = log.link6, log.hc, log.ht, log.cmd

        qc, dqc = chaser_q(), chaser_dq()
        qt_l, dqt_l = target_q().tolist(), target.getVelocities().tolist()
        h_c = _spatial_momentum_about_origin(chaser_M(), dqc, qc[3:6]).tolist()
        h_t = _spatial_momentum_about_origin(
            target.getMassMatrix(), np.array(dqt_l), np.array(qt_l[3:6])
        ).tolist()
        qc_l = qc.tolist()
        R_t = _free_joint_rotation(qt_l[:3])
        force_b: Sequence[float] = [0.0, 0.0, 0.0]
        torque_b: Sequence[float] = [0.0, 0.0, 0.0]
        tau_target_body: list[float] = [0.0, 0.0, 0.0]
        zero3: Vec3 = (0.0, 0.0, 0.0)
        report_every = max(1, n_steps // 200)
        step_wrench: list[tuple[Sequence[float], Sequence[float]]] = []
        t_wall = time.perf_counter()
        for k in range(n_rows):
            R_b = _free_joint_rotation(qc_l[:3])
            log_qc.append(qc)
            log_dqc.append(dqc)
            log_qt.append(qt_l)
            log_dqt.append(dqt_l)
            log_link6.append(link6_transform().matrix())
            log_hc.append(h_c)
            log_ht.append(h_t)
            if k == n_steps:
                break
            for every, sampler in samplers:
                if k % every == 0:
                    sampler.sample(k * dt_ctrl, qc, np.array(qt_l))
            if k % gnc_every == 0:
                # The navigation inputs are built as before, from DART's base frame and
                # scipy's rotation vector map: the guidance differentiates numerically, which
                # turns a rounding-level change of its input into ~1e-9 N of command. At
                # 1 step in 20 the slower calls cost ~1 µs a step.
                R_b_dart = m.base.getWorldTransform().rotation()
                base_state = _rigid_state(qc, dqc, R_b_dart)
                target_state = _rigid_state(np.array(qt_l), np.array(dqt_l))
                nav = self.navigator.update(k * dt_ctrl, base_state, target_state)
                cmd = self.controller.command(nav)
                if arm is not None:
                    arm.on_nav(nav)
                if cmd.segments is None:
                    force_b = np.asarray(cmd.force_base_xyz, dtype=float).tolist()
                    torque_b = np.asarray(cmd.torque_base_xyz, dtype=float).tolist()
                    step_wrench = []
                else:
                    # Thruster pulses: the wrench of each control step of the period.
                    step_wrench = [(f, t) for n, f, t in cmd.segments for _ in range(n)]
                    pad = gnc_every - len(step_wrench)
                    step_wrench += [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))] * max(pad, 0)
            if step_wrench:
                force_b, torque_b = step_wrench[k % gnc_every]
            if k % tgt_every == 0:
                omega_body = np.array(mat3_t_vec(R_t, dqt_l[:3]))
                tau = self.target_controller.torque_body(mat3_array(R_t), omega_body)
                tau_target_body = tau.tolist()
            fb, tb = force_b, torque_b
            if arm is None:
                tau_joints = joint_torques(qc[6:], dqc[6:])
            else:
                tau_joints = arm.torques(k * dt_ctrl, qc, dqc)
                if not step_wrench:
                    # CP&C: the arm's reaction fed forward to the base, within its actuators
                    # (a thruster-commanding controller allocates it itself: no segments
                    # are changed here).
                    ff_f, ff_t = arm.base_feedforward()
                    fb = np.clip(np.add(force_b, ff_f), -max_f, max_f).tolist()
                    tb = np.clip(np.add(torque_b, ff_t), -max_t, max_t).tolist()
            tau_joints_l = np.asarray(tau_joints, dtype=float).tolist()
            log_cmd.append((*fb, *tb, *tau_joints_l, *tau_target_body))
            if flush is not None and len(log_cmd) >= block_rows:
                flush(log, False)  # every logged row has its command: hand them on

            # External wrench on the chaser, about the base CM, world axes.
            f_c = mat3_vec(R_b, fb)
            tau_c = mat3_vec(R_b, tb)
            if n_orbit:
                com = chaser_com().tolist()
                a_c = cw_acceleration_xyz(com, chaser_com_v().tolist(), n_orbit)
                f_cw = (m_chaser * a_c[0], m_chaser * a_c[1], m_chaser * a_c[2])
                lever = (com[0] - qc_l[3], com[1] - qc_l[4], com[2] - qc_l[5])
                t_cw = cross_vec3(lever, f_cw)
                f_c = (f_c[0] + f_cw[0], f_c[1] + f_cw[1], f_c[2] + f_cw[2])
                tau_c = (tau_c[0] + t_cw[0], tau_c[1] + t_cw[1], tau_c[2] + t_cw[2])
                a_t = cw_acceleration_xyz(qt_l[3:6], dqt_l[3:6], n_orbit)
                f_t = (m_target * a_t[0], m_target * a_t[1], m_target * a_t[2])
            else:
                f_t = zero3
            tau_t = mat3_vec(R_t, tau_target_body)
            gen_c = np.array((*tau_c, *f_c, *tau_joints_l))
            gen_t = np.array((*tau_t, *f_t))
            for sub in range(substeps):
                set_chaser_f(gen_c)
                set_target_f(gen_t)
                # Momentum changes by the external impulse, about Σ_O2's origin; the base
                # moves little in one step, so the lever arm is that at the step's start.
                h_c = _add_impulse(h_c, dt, tau_c, f_c, qc_l[3:6])
                h_t = _add_impulse(h_t, dt, tau_t, f_t, qt_l[3:6])
                world_step()
                qc = chaser_q()
                qc_l, qt_l = qc.tolist(), target_q().tolist()
                R_t = _free_joint_rotation(qt_l[:3])
                if last_contacts().getNumContacts() or n_constraints():
                    # DART's constraint solver exchanged impulses between the two (contact,
                    # or the gripper's weld): its momenta are the new reference.
                    dqc = chaser_dq()
                    dqt_l = target.getVelocities().tolist()
                    h_c = _spatial_momentum_about_origin(chaser_M(), dqc, qc[3:6]).tolist()
                    h_t = _spatial_momentum_about_origin(
                        target.getMassMatrix(), np.array(dqt_l), np.array(qt_l[3:6])
                    ).tolist()
                else:
                    dqc = project_root_twist(chaser_M(), chaser_dq(), qc_l[3:6], h_c)
                    dqt_l = _project_rigid_body(R_t, target_I_inv, m_target, qt_l[3:6], h_t)
                    set_chaser_dq(dqc)
                    set_target_dq(dqt_l)
                if monitor is not None:
                    monitor.after_step(k * dt_ctrl + (sub + 1) * dt)
            if progress is not None and k % report_every == 0:
                progress(k, n_steps)
        return time.perf_counter() - t_wall

    def _truth(
        self,
        t: FloatArray,
        qc: FloatArray,
        dqc: FloatArray,
        qt: FloatArray,
        dqt: FloatArray,
        link6: FloatArray,
        h: FloatArray,
        cmd: FloatArray,
    ) -> TruthTrajectory:
        """Vectorised frames of the logged states (Σ_R1, Σ_R2, Σ_Cap, Σ_E)."""
        n = t.shape[0]
        rot_b = Rotation.from_rotvec(qc[:, :3])
        rot_t = Rotation.from_rotvec(qt[:, :3])
        T_o2_from_base = np.tile(np.eye(4), (n, 1, 1))
        T_o2_from_base[:, :3, :3], T_o2_from_base[:, :3, 3] = rot_b.as_matrix(), qc[:, 3:6]
        T_o2_from_target = np.tile(np.eye(4), (n, 1, 1))
        T_o2_from_target[:, :3, :3], T_o2_from_target[:, :3, 3] = rot_t.as_matrix(), qt[:, 3:6]
        T_r1_from_o2 = invert_transform(T_o2_from_base @ self.T_base_from_r1)
        T_r1_from_r2 = T_r1_from_o2 @ T_o2_from_target @ self.T_target_from_r2
        T_r1_from_cap = T_r1_from_o2 @ T_o2_from_target @ self.T_target_from_cap
        T_o2_from_ee = link6 @ self.T_link6_from_ee
        T_r1_from_ee = T_r1_from_o2 @ T_o2_from_ee

        def quat(T: FloatArray) -> FloatArray:
            return quat_wxyz_from_rotation(Rotation.from_matrix(T[:, :3, :3]))

        return TruthTrajectory(
            time_s=t,
            base_position_xyz=qc[:, 3:6],
            base_quat_wxyz=quat_wxyz_from_rotation(rot_b),
            base_velocity_xyz=dqc[:, 3:6],
            base_omega_xyz=dqc[:, :3],
            joint_angles_rad=qc[:, 6:],
            joint_rates_rad_s=dqc[:, 6:],
            target_position_xyz=qt[:, 3:6],
            target_quat_wxyz=quat_wxyz_from_rotation(rot_t),
            target_velocity_xyz=dqt[:, 3:6],
            target_omega_xyz=dqt[:, :3],
            r1_r2_position_xyz=T_r1_from_r2[:, :3, 3],
            r1_r2_quat_wxyz=quat(T_r1_from_r2),
            r1_cap_position_xyz=T_r1_from_cap[:, :3, 3],
            r1_cap_quat_wxyz=quat(T_r1_from_cap),
            ee_position_xyz=T_o2_from_ee[:, :3, 3],
            ee_quat_wxyz=quat(T_o2_from_ee),
            r1_ee_position_xyz=T_r1_from_ee[:, :3, 3],
            r1_ee_quat_wxyz=quat(T_r1_from_ee),
            momentum_linear_xyz=h[:, 3:],
            momentum_angular_xyz=h[:, :3],
            base_force_xyz=cmd[:, :3],
            base_torque_xyz=cmd[:, 3:6],
            joint_torques_nm=cmd[:, 6:12],
            target_torque_xyz=cmd[:, 12:],
        )
