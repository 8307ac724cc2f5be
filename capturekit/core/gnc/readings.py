"""What the chaser's sensors hand its navigation, guidance, control and arm: frozen records
of readings, and nothing of the simulator.

The simulator synthesises each reading from its truth (``sim.chaser_sensors``: the rate
gyro, the joint encoders, the wrist force/torque sensor; ``sim.sensors`` and
``stages.sensors``: the cameras' poses) and hands the chaser these records only. The
closed-loop GNC (``core.gnc.closed_loop.ClosedLoopGNC.update``) takes a ``GyroReading``
and the vision results; the arm's servo (``core.arm.servo.ArmServo.torques``) an
``ArmReadings`` and the navigation's ``NavState``. Their arrays are read-only copies, so a
record cannot be changed after it was read out (``tests/core/gnc/test_readings.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.spatial.frames import FloatArray


def _frozen_array(value: ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    out = np.array(value, dtype=float)  # a copy
    if out.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {out.shape}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class GyroReading:
    """The base's rate gyro at one GNC instant: true rate + bias + noise, base axes."""

    time_s: float
    rate_rad_s: FloatArray  # (3,)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate_rad_s", _frozen_array(self.rate_rad_s, (3,), "rate_rad_s"))


@dataclass(frozen=True)
class WristWrench:
    """The wrist force/torque sensor's reading: the wrench the bodies beyond the wrist (link
    6, its gripper) receive from contacts, about the origin of link 6's frame, in its axes."""

    force_n: FloatArray  # (3,)
    torque_nm: FloatArray  # (3,)

    def __post_init__(self) -> None:
        object.__setattr__(self, "force_n", _frozen_array(self.force_n, (3,), "force_n"))
        object.__setattr__(self, "torque_nm", _frozen_array(self.torque_nm, (3,), "torque_nm"))

    @property
    def force_magnitude_n(self) -> float:
        return float(np.linalg.norm(self.force_n))

    @property
    def torque_magnitude_nm(self) -> float:
        return float(np.linalg.norm(self.torque_nm))


@dataclass(frozen=True)
class ArmReadings:
    """The arm's sensors at one control step: the joint encoders (angles and rates, with
    their quantisation and noise) and, where one is fitted, the wrist force/torque sensor."""

    time_s: float
    joint_angles_rad: FloatArray  # (6,)
    joint_rates_rad_s: FloatArray  # (6,)
    wrist: WristWrench | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name.startswith("joint_"):
                value = _frozen_array(getattr(self, f.name), (6,), f.name)
                object.__setattr__(self, f.name, value)
