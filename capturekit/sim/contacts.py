"""Contacts between the chaser and the target, and their clearance, from DART's collision
checking.

Contacts. DART's world checks collisions at every step (FCL, every shape of both skeletons:
the base box, the link cylinders, the gripper's fingers, the target's bus, panel and three
support bars) and its constraint solver answers them with contact impulses. The monitor
reads that step's result (``World.getLastCollisionResult``: ~1 µs when there is none) after
every step, so no contact goes unreported; consecutive steps of one pair of bodies make one
record, with its start time, duration and deepest penetration.

Clearance. dartpy binds FCL's distance query only within one collision group
(``CollisionGroup.distance``), so the monitor keeps one two-shape group per pair (chaser
shape, target shape) and takes the smallest distance over the pairs. 75 pairs cost about
0.1 ms a query (``tests/sim/test_contacts.py`` measures it); the monitor asks at
``distance_rate_hz`` (20 Hz by default), with the smallest value also per target solid.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import dartpy as dart
import numpy as np

from capturekit.core.spatial.frames import FloatArray
from capturekit.sim.models import Models

log = logging.getLogger(__name__)


@dataclass
class ContactRecord:
    """One contact episode between a chaser body and the target (or two chaser bodies)."""

    time_s: float
    body_a: str
    body_b: str
    shape_a: str
    shape_b: str
    depth_m: float  # deepest penetration during the episode
    point_xyz: FloatArray  # first contact point, Σ_O2
    duration_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "time_s": round(self.time_s, 6),
            "body_a": self.body_a,
            "body_b": self.body_b,
            "shape_a": self.shape_a,
            "shape_b": self.shape_b,
            "depth_m": float(self.depth_m),
            "duration_s": round(self.duration_s, 6),
            "point_xyz": [float(x) for x in self.point_xyz],
        }


@dataclass
class _Pair:
    chaser_body: str
    chaser_shape: str
    target_shape: str
    group: Any  # dart.collision.CollisionGroup


@dataclass
class ClearanceSample:
    time_s: float
    distance_m: float
    chaser_shape: str
    target_shape: str


@dataclass
class ContactMonitor:
    """Reports chaser–target contacts and tracks the smallest clearance (module docstring).

    Call ``after_step(time_s)`` after each DART step (the simulator does, when given one).
    """

    models: Models
    distance_rate_hz: float = 20.0
    contacts: list[ContactRecord] = field(default_factory=list)
    min_clearance: ClearanceSample | None = None
    min_clearance_by_target_shape: dict[str, float] = field(default_factory=dict)
    distance_queries: int = 0
    distance_time_s: float = 0.0

    def __post_init__(self) -> None:
        m = self.models
        self._shape_body: dict[str, str] = {}
        for skel in (m.chaser, m.target):
            for body in skel.getBodyNodes():
                for i in range(body.getNumShapeNodes()):
                    self._shape_body[body.getShapeNode(i).getName()] = body.getName()
        detector = m.world.getConstraintSolver().getCollisionDetector()
        self._pairs: list[_Pair] = []
        target_nodes = [
            m.target_body.getShapeNode(i) for i in range(m.target_body.getNumShapeNodes())
        ]
        for body in m.chaser.getBodyNodes():
            for i in range(body.getNumShapeNodes()):
                node = body.getShapeNode(i)
                for t_node in target_nodes:
                    group = detector.createCollisionGroup()
                    group.addShapeFrame(node)
                    group.addShapeFrame(t_node)
                    self._pairs.append(
                        _Pair(body.getName(), node.getName(), t_node.getName(), group)
                    )
        self._option = dart.collision.DistanceOption(False, 0.0)
        self._result = dart.collision.DistanceResult()
        self._open: dict[tuple[str, str], ContactRecord] = {}
        self._ignored: set[tuple[str, str]] = set()
        self._next_distance_s = -np.inf
        self._period = 1.0 / self.distance_rate_hz
        self._last_time = 0.0

    # ---- contacts ---------------------------------------------------------------------

    def after_step(self, time_s: float) -> None:
        """Read the contacts of the step that ended at ``time_s``; query the clearance when
        its period has passed."""
        result = self.models.world.getLastCollisionResult()
        dt = time_s - self._last_time
        self._last_time = time_s
        if result.getNumContacts():
            self._record(time_s, dt, result)
        elif self._open:
            self._open.clear()
        if time_s >= self._next_distance_s:
            self._next_distance_s = time_s + self._period
            self.query_clearance(time_s)

    def _record(self, time_s: float, dt: float, result: Any) -> None:
        now: dict[tuple[str, str], tuple[str, str, float, FloatArray]] = {}
        for c in result.getContacts():
            sa = c.collisionObject1.getShapeFrame().getName()
            sb = c.collisionObject2.getShapeFrame().getName()
            ba, bb = self._shape_body.get(sa, sa), self._shape_body.get(sb, sb)
            if ba == "target" and bb != "target":  # the chaser's body first
                ba, bb, sa, sb = bb, ba, sb, sa
            key = (ba, bb)
            if key in self._ignored:
                continue
            depth = float(c.penetrationDepth)
            if key not in now or depth > now[key][2]:
                now[key] = (sa, sb, depth, np.asarray(c.point, dtype=float).copy())
        for key, (sa, sb, depth, point) in now.items():
            rec = self._open.get(key)
            if rec is None:
                rec = ContactRecord(time_s, key[0], key[1], sa, sb, depth, point)
                self.contacts.append(rec)
                self._open[key] = rec
                log.info(
                    "contact %s–%s (%s, %s) at %.3f s, depth %.4f m",
                    key[0], key[1], sa, sb, time_s, depth,
                )  # fmt: skip
            else:
                rec.duration_s += dt
                rec.depth_m = max(rec.depth_m, depth)
        for key in [k for k in self._open if k not in now]:
            del self._open[key]

    def ignore(self, chaser_body: str, target_body: str = "target") -> None:
        """Stop reporting contacts and clearance of one pair (a body holding the other)."""
        self._ignored.add((chaser_body, target_body))
        self._pairs = [p for p in self._pairs if p.chaser_body != chaser_body]

    # ---- clearance --------------------------------------------------------------------

    def query_clearance(self, time_s: float) -> ClearanceSample:
        """The smallest distance between a chaser shape and a target shape now (FCL)."""
        t0 = time.perf_counter()
        best = ClearanceSample(time_s, np.inf, "", "")
        by_shape = self.min_clearance_by_target_shape
        for p in self._pairs:
            d = float(p.group.distance(self._option, self._result))
            if d < by_shape.get(p.target_shape, np.inf):
                by_shape[p.target_shape] = d
            if d < best.distance_m:
                best = ClearanceSample(time_s, d, p.chaser_shape, p.target_shape)
        self.distance_queries += 1
        self.distance_time_s += time.perf_counter() - t0
        if self.min_clearance is None or best.distance_m < self.min_clearance.distance_m:
            self.min_clearance = best
        return best

    @property
    def min_clearance_m(self) -> float:
        return float("nan") if self.min_clearance is None else self.min_clearance.distance_m

    def reset_clearance(self) -> None:
        """Forget the smallest clearance so far (e.g. when the capture starts)."""
        self.min_clearance = None
        self.min_clearance_by_target_shape = {}

    def summary(self) -> dict[str, Any]:
        """The figures for events.json: contacts and the smallest clearance."""
        mc = self.min_clearance
        return {
            "min_clearance_m": None if mc is None else float(mc.distance_m),
            "min_clearance_time_s": None if mc is None else round(mc.time_s, 6),
            "min_clearance_pair": None if mc is None else [mc.chaser_shape, mc.target_shape],
            "min_clearance_by_target_shape_m": {
                k: float(v) for k, v in sorted(self.min_clearance_by_target_shape.items())
            },
            "collisions": [c.to_dict() for c in self.contacts],
        }
