"""What the chaser's sensors hand its navigation, guidance, control and arm: frozen records
of readings, and nothing of the simulator.

The simulator synthesises each reading from its truth (``sim.chaser_sensors``: the rate
gyro, the joint encoders, the wrist force/torque sensor; ``sim.sensors`` and
``stages.sensors``: the cameras' poses) and hands the chaser these records only. The
closed-loop GNC (``core.gnc.closed_loop.ClosedLoopGNC.update``) takes a ``GyroReading``
and the vision results; the arm's servo (``core.arm.servo.ArmServo.torques``) an
``ArmReadings`` and the navigation's ``NavState``. Their arrays are read-only copies, so a
record cannot be changed after it was read out (``tests/core/gnc/test_readings.py``).

A record is validated where it is made (its ``__post_init__``), once: an array that is
already what the record keeps — a float64 array of the record's shape, read-only and owning
its memory, as the simulator's sensors hand out the arrays they have just computed — is
kept as it is instead of copied (nobody holds a writable view of it), so the 200 Hz
readings cost no copies (issue 14).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.spatial.frames import FloatArray

_FLOAT = np.dtype(np.float64)


def frozen(value: FloatArray) -> FloatArray:
    """``value`` made read-only, for a record: a sensor's own freshly computed array."""
    value.setflags(write=False)
    return value


def _frozen_array(value: ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    if (
        type(value) is np.ndarray
        and value.flags.owndata
        and not value.flags.writeable
        and value.dtype == _FLOAT
        and value.shape == shape
    ):
        return value  # already read-only and its own: nothing can change it through a view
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
        for name in ("joint_angles_rad", "joint_rates_rad_s"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name), (6,), name))
