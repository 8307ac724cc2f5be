"""The chaser's own sensors, synthesised from the simulator's truth: the base's rate gyro,
the arm's joint encoders and the wrist force/torque sensor.

These are the simulator's side of the line that ``core.gnc.readings`` draws: each reads
the truth (DART's state, its contacts) and hands out a reading record with the sensor's
errors; the navigation, the guidance, the control and the arm's servo get those records
and nothing else.

- ``Gyro``: true rate + bias (random walk) + white noise, at the GNC rate
  (``navigation.gyro``).
- ``JointEncoders``: the joint angles quantised to ``counts_per_revolution`` and the rates
  with white noise (``chaser.encoders``), at the control rate.
- ``WristForceTorqueSensor``: the contact forces DART's constraint solver applied to link
  6 (its cylinders, the palm and the fingers: everything beyond the wrist) in each physics
  step, as a wrench about the origin of link 6's frame in its axes, averaged over the
  control step, plus white noise (``chaser.wrist_sensor``). Contacts on links 1–5 or the
  base do not load the wrist and are not in it (a real wrist sensor does not feel them
  either); the simulator's ``ContactMonitor`` still records every contact for the report.
- ``SensedNavigator``: the simulator's ``Navigator`` for the closed loop: at each GNC
  instant the gyro reads the base's true rate and ``ClosedLoopGNC.update`` gets the reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.config.scenario import EncodersConfig, GyroConfig, WristSensorConfig
from capturekit.core.gnc.closed_loop import ClosedLoopGNC
from capturekit.core.gnc.control import NavState, RigidState
from capturekit.core.gnc.readings import ArmReadings, GyroReading, WristWrench, frozen
from capturekit.core.spatial.frames import FloatArray
from capturekit.sim.models import Models

SENSOR_STREAMS = {"gyro": 0x6779, "encoders": 0x656E, "wrist": 0x7772}
"""Each sensor's random stream, spawned from the scenario seed with this key ("gy", "en",
"wr"): apart from one another and from the images'."""


def sensor_rng(seed: int, sensor: str) -> np.random.Generator:
    """The random stream of one of ``SENSOR_STREAMS``."""
    return np.random.default_rng(np.random.SeedSequence([seed, SENSOR_STREAMS[sensor]]))


class Gyro:
    """Rate gyro: truth + bias (random walk) + white noise, sampled at the GNC rate."""

    def __init__(self, config: GyroConfig, sample_s: float, rng: np.random.Generator):
        self.sample_s = float(sample_s)
        self._rng = rng
        self._sigma_n = math.radians(config.noise_density_deg_sqrt_s) / math.sqrt(sample_s)
        self._sigma_walk = math.radians(config.bias_walk_deg_s_sqrt_s) * math.sqrt(sample_s)
        self.bias = rng.normal(0.0, math.radians(config.bias_initial_deg_s), 3)

    @property
    def noise_variance_rad2_s2(self) -> float:
        """Variance of one sample's white noise (the bias aside), per axis."""
        return self._sigma_n**2

    def sample(self, omega_body_true: ArrayLike) -> FloatArray:
        out = np.asarray(omega_body_true, float) + self.bias + self._rng.normal(0, self._sigma_n, 3)
        self.bias = self.bias + self._rng.normal(0.0, self._sigma_walk, 3)
        return frozen(out)  # a new array: the reading keeps it without a copy


class EncoderSource(Protocol):
    """Where the arm's encoders are read (``sim.arm_control.ArmController``)."""

    def encoder_readings(self, time_s: float) -> ArmReadings: ...


class SensedNavigator:
    """The closed loop's navigation as the simulator calls it (``core.gnc.control.Navigator``):
    the gyro reads the base's true rate, and the GNC is handed the reading only, with the
    arm's encoders' latest reading where the chaser has an arm (``arm``)."""

    def __init__(self, gnc: ClosedLoopGNC, gyro: Gyro, arm: EncoderSource | None = None):
        self.gnc = gnc
        self.gyro = gyro
        self.arm = arm

    def update(self, time_s: float, base: RigidState, target: RigidState) -> NavState:
        omega_body = base.R_o2_from_body.T @ base.omega_xyz
        reading = GyroReading(time_s, self.gyro.sample(omega_body))
        encoders = self.arm.encoder_readings(time_s) if self.arm is not None else None
        return self.gnc.update(reading, encoders)


class JointEncoders:
    """The arm's joint encoders (``chaser.encoders``): angles quantised to the nearest
    count, rates with white noise."""

    def __init__(self, config: EncodersConfig, rng: np.random.Generator):
        self.config = config
        n = config.counts_per_revolution
        self._step = 2.0 * math.pi / n if n > 0 else 0.0
        self._rate_sigma = math.radians(config.rate_noise_deg_s)
        self._rng = rng

    @property
    def angle_step_rad(self) -> float:
        """One count (0: ideal angles)."""
        return self._step

    def read(self, angles_rad: ArrayLike, rates_rad_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(angles, rates) as the encoders give them, from the true ones (6,): new arrays,
        read-only, that an ``ArmReadings`` keeps without a copy.

        ``np.rint`` is ``np.round``'s rounding (half to even) without its dispatch, and the
        rates' noise the same draws of the same stream: the readings of before bit for bit.
        """
        q = np.asarray(angles_rad, dtype=float)
        qd = np.asarray(rates_rad_s, dtype=float)
        step = self._step
        q = np.rint(q / step) * step if step else q.copy()
        if self._rate_sigma:
            qd = qd + self._rng.normal(0.0, self._rate_sigma, qd.shape)
        else:
            qd = qd.copy()
        return frozen(q), frozen(qd)


@dataclass
class WristForceTorqueSensor:
    """The wrist force/torque sensor (module docstring): a simulator ``StepMonitor``
    (``after_step`` after every DART step) read once per control step (``read``)."""

    models: Models
    config: WristSensorConfig
    rng: np.random.Generator
    readings: list[tuple[float, FloatArray, FloatArray]] = field(default_factory=list)

    def __post_init__(self) -> None:
        link6 = self.models.links[5]
        self._body = link6
        self._shapes = {link6.getShapeNode(i).getName() for i in range(link6.getNumShapeNodes())}
        self._sum = np.zeros(6)  # force (world axes), torque about link 6's origin (world)
        self._steps = 0
        self._touched = False  # a contact on link 6 since the last reading
        c = self.config
        self._sigma = np.array([c.force_noise_n] * 3 + [c.torque_noise_nm] * 3)

    def contact_wrench_world(self) -> FloatArray:
        """[force; torque about link 6's origin] the last DART step's contacts applied to
        link 6, world axes (DART's ``Contact.force`` acts on ``collisionObject1``'s body)."""
        out = np.zeros(6)
        result = self.models.world.getLastCollisionResult()
        if not result.getNumContacts():
            return out
        origin = np.asarray(self._body.getWorldTransform().translation(), dtype=float)
        for c in result.getContacts():
            first = c.collisionObject1.getShapeFrame().getName() in self._shapes
            second = c.collisionObject2.getShapeFrame().getName() in self._shapes
            if first == second:  # not link 6's, or link 6 against itself
                continue
            f = np.asarray(c.force, dtype=float) * (1.0 if first else -1.0)
            out[:3] += f
            out[3:] += np.cross(np.asarray(c.point, dtype=float) - origin, f)
        return out

    def after_step(self, time_s: float) -> None:
        self._steps += 1
        if self.models.world.getLastCollisionResult().getNumContacts():
            self._sum += self.contact_wrench_world()
            self._touched = True

    def read(self, time_s: float) -> WristWrench:
        """The reading for the control step that ended at ``time_s``: the mean contact wrench
        over its physics steps, in link 6's frame, with the sensor's noise."""
        noise = self.rng.normal(0.0, 1.0, 6) * self._sigma
        if self._touched:
            mean = self._sum / max(self._steps, 1)
            R_6w = np.asarray(self._body.getWorldTransform().rotation(), dtype=float).T
            noise[:3] += R_6w @ mean[:3]
            noise[3:] += R_6w @ mean[3:]
            self._sum, self._touched = np.zeros(6), False
        self._steps = 0
        force, torque = frozen(noise[:3].copy()), frozen(noise[3:].copy())
        self.readings.append((time_s, force, torque))
        return WristWrench(force, torque)

    def log(self) -> dict[str, Any]:
        """The readings so far as arrays: time (n,), force (n, 3), torque (n, 3)."""
        if not self.readings:
            return {"time": np.zeros(0), "force": np.zeros((0, 3)), "torque": np.zeros((0, 3))}
        t, f, tau = zip(*self.readings, strict=True)
        return {"time": np.array(t), "force": np.array(f), "torque": np.array(tau)}
