"""What the simulation loop calls out to: progress, sensors sampled from the truth, the
arm's servo and a per-step monitor (``sim.engine.Simulator``'s hooks)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from capturekit.core.gnc.control import NavState
from capturekit.core.spatial.frames import FloatArray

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


class StepMonitors:
    """Several ``StepMonitor``s as one (the simulator takes one): the contact bookkeeping and
    the wrist force/torque sensor, called in order after every DART step."""

    def __init__(self, *monitors: StepMonitor):
        self.monitors = monitors

    def after_step(self, time_s: float) -> None:
        for m in self.monitors:
            m.after_step(time_s)
