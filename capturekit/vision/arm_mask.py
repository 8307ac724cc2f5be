"""Where the chaser's own arm spoils a line's edge: the stations its projected silhouette
covers in either image, or runs near (``ArmSilhouette.hidden_stations``).

During the capture the arm reaches in front of the support and hides part of it; its edges
and its bright links are no edges of the support. The chaser knows where its arm is: its
joint encoders' angles at the image time (``FrameInfo.arm_joint_angles_rad``) and its own
geometry (``core.arm.kinematics.ArmGeometry``, the links' solids of
``core.spatial.geometry.chaser_solids``), never the simulator's state. Each solid is a
capsule about its axis here (a link's cylinder of its radius, a finger's box of the
half-diagonal of its section: a little larger than the solid, never smaller), placed in
Σ_R1 by the chain.

A station (a point of a model line, where ``refine`` measures the edge) is no measurement
where the ray from a camera's centre through it, on to well behind it, passes within a
capsule's radius plus ``MARGIN_PX`` pixels (at the capsule's distance along the ray) of the
capsule's axis: the arm hides it, or the arm's outline runs through the ± 4 px searched
across the line, or the arm is the bright background just beyond the edge. A group of
stations (``refine``'s averaged profiles) is no measurement if any of its stations is not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.arm.kinematics import ArmGeometry
from capturekit.core.config.scenario import ChaserConfig
from capturekit.core.spatial.frames import FloatArray, invert_transform
from capturekit.core.spatial.geometry import SolidKind, chaser_solids
from capturekit.vision.model_fit import SEARCH_PX, ModelLines

# Beyond the silhouette: refine's search across the line (± SEARCH_PX), the edge's blur
# (anti-aliasing, the gradient's smoothing) and the arm's motion since the encoders' reading.
MARGIN_PX = SEARCH_PX + 2.0
BEHIND = 3.0  # the ray goes on to this many times the station's distance (the arm behind)


@dataclass(frozen=True)
class ArmSilhouette:
    """The arm's solids as capsules in their links' frames (the module doc)."""

    geometry: ArmGeometry
    link: np.ndarray  # (N,) link index 0–5 of each capsule
    ends_in_link: FloatArray  # (N, 2, 3) the capsule's axis
    radius_m: FloatArray  # (N,)

    @classmethod
    def of(cls, chaser: ChaserConfig) -> ArmSilhouette:
        """From the chaser's design: the arm's links and its gripper's fingers."""
        link, ends, radius = [], [], []
        for i, solids in enumerate(chaser_solids(chaser)[1:]):
            for s in solids:
                size = np.asarray(s.size, float)
                if s.kind is SolidKind.CYLINDER:
                    half, r = 0.5 * size[2], size[0]
                    axis = 2
                else:  # a box: about its longest axis, the half-diagonal of its section
                    axis = int(np.argmax(size))
                    half = 0.5 * size[axis]
                    r = 0.5 * float(np.linalg.norm(np.delete(size, axis)))
                a = np.zeros(3)
                a[axis] = half
                T = s.T_body_from_solid
                ends.append(np.stack([T[:3, :3] @ -a + T[:3, 3], T[:3, :3] @ a + T[:3, 3]]))
                link.append(i)
                radius.append(r)
        return cls(
            ArmGeometry.from_config(chaser),
            np.asarray(link, int),
            np.asarray(ends, float),
            np.asarray(radius, float),
        )

    def capsules_r1(self, joint_angles_rad: ArrayLike) -> FloatArray:
        """(N, 2, 3) the capsules' axes in Σ_R1 at the encoders' joint angles."""
        T_base = self.geometry.link_transforms_batch(np.asarray(joint_angles_rad, float)[None])[0]
        T = invert_transform(self.geometry.T_base_from_r1) @ T_base[self.link]  # (N, 4, 4)
        out: FloatArray = np.einsum("nij,nkj->nki", T[:, :3, :3], self.ends_in_link)
        return out + T[:, None, :3, 3]

    def hidden_stations(
        self,
        capsules_r1: FloatArray,
        centres_r1: FloatArray,
        focal_px: float,
        T_r1_from_r2: FloatArray,
        lines: ModelLines,
        fractions: FloatArray,
        group: int,
    ) -> tuple[np.ndarray | None, float]:
        """(2, 6, S / group) the groups of stations (at ``fractions`` of each line, S of
        them, ``group`` consecutive ones a group) the arm spoils at the support's pose
        ``T_r1_from_r2`` (None where it spoils none), and the angle (rad) by which the
        nearest capsule's bounding cone misses the support's in either camera (≤ 0: one
        does not, and its stations were looked at): while the support moves by less than
        that (``motion_bound_rad``) and the arm not at all, it spoils none."""
        R, t = T_r1_from_r2[:3, :3], T_r1_from_r2[:3, 3]
        ends = lines.ends_r2 @ R.T + t  # (2, 6, 2, 3), Σ_R1
        gap = self._gaps(capsules_r1, centres_r1, ends, MARGIN_PX / focal_px)
        near = gap <= 0.0
        if not near.any():
            return None, float(gap.min())
        a, b = ends[:, :, 0], ends[:, :, 1]  # (2, 6, 3)
        X = a[:, :, None, :] + fractions[None, None, :, None] * (b - a)[:, :, None, :]
        spoilt = np.zeros(X.shape[:3], bool)
        for c in np.flatnonzero(near.any(axis=1)):
            caps = capsules_r1[near[c]]
            O = centres_r1[c]
            ray = BEHIND * (X[c] - O)  # (6, S, 3)
            length = np.linalg.norm(ray, axis=-1)
            dist, along = _segment_distances(O, ray[..., None, :], caps[:, 0], caps[:, 1])
            reach = self.radius_m[near[c]] + (MARGIN_PX / focal_px) * along * length[..., None]
            spoilt[c] = (dist < reach).any(axis=-1)
        if not spoilt.any():
            return None, 0.0
        return np.asarray(spoilt.reshape(*spoilt.shape[:2], -1, group).any(axis=-1)), 0.0

    def _gaps(
        self, capsules_r1: FloatArray, centres_r1: FloatArray, X: FloatArray, margin_rad: float
    ) -> FloatArray:
        """(2, N) the angle (rad) by which each capsule's bounding sphere misses the
        support's (about its lines' ends ``X``, (2, ..., 3)) and ``margin_rad`` as each
        camera sees them; those that miss hide nothing (at Θ0 the arm is out of view, and
        during the capture its links near the base are). A camera inside a sphere: −1."""
        S = X.reshape(2, -1, 3).mean(axis=1)  # (2, 3): each image's lines' centre
        r_s = np.linalg.norm(X.reshape(2, -1, 3) - S[:, None], axis=-1).max(axis=1)
        C = capsules_r1.mean(axis=1)  # (N, 3)
        r_c = 0.5 * np.linalg.norm(capsules_r1[:, 1] - capsules_r1[:, 0], axis=-1)
        r_c = r_c + self.radius_m
        to_s = S - centres_r1  # (2, 3)
        to_c = C[None] - centres_r1[:, None]  # (2, N, 3)
        d_s, d_c = np.linalg.norm(to_s, axis=-1), np.linalg.norm(to_c, axis=-1)
        cos = np.einsum("ci,cni->cn", to_s, to_c) / (d_s[:, None] * d_c)
        apart = np.arccos(np.clip(cos, -1.0, 1.0))
        half_s = np.arcsin(np.minimum(1.0, r_s / d_s))[:, None]
        half_c = np.arcsin(np.minimum(1.0, r_c / np.maximum(d_c, 1e-9)))
        gap = apart - (half_s + half_c + margin_rad)
        return np.asarray(np.where(d_c <= r_c, -1.0, gap))


def motion_bound_rad(T0_r1_from_r2: FloatArray, T_r1_from_r2: FloatArray, reach_m: float) -> float:
    """A bound on the angle by which any point within ``reach_m`` of Σ_R2's origin (the
    support's lines) turns between the poses ``T0`` and ``T``, as seen from any point within
    0.5 m of Σ_R1's origin (the cameras). Plain floats: it runs every tracked frame."""
    R0, R = T0_r1_from_r2[:3, :3], T_r1_from_r2[:3, :3]
    cos_turn = 0.5 * (float(np.einsum("ij,ij", R0, R)) - 1.0)  # trace(R0ᵀ R)
    turn = math.acos(min(1.0, max(-1.0, cos_turn)))
    t0, t = T0_r1_from_r2[:3, 3].tolist(), T_r1_from_r2[:3, 3].tolist()
    moved = math.dist(t0, t) + turn * reach_m
    distance = math.hypot(*t0) - reach_m - moved - 0.5
    return moved / distance if distance > 0.0 else math.inf


def _segment_distances(
    O: FloatArray, d: FloatArray, P0: FloatArray, P1: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The shortest distance between segments O + s d (s in [0, 1]) and P0 → P1 (the
    arrays broadcast over their leading axes), and the s of its point on the first."""
    e = P1 - P0
    w = O - P0
    aa = np.einsum("...i,...i", d, d)
    bb = np.einsum("...i,...i", d, e)
    cc = np.einsum("...i,...i", e, e)
    dd = np.einsum("...i,...i", d, w)
    ee = np.einsum("...i,...i", e, w)
    den = aa * cc - bb * bb
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(den > 1e-12 * aa * cc, (bb * ee - cc * dd) / den, 0.0)
    s = np.clip(s, 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.where(cc > 0.0, (bb * s + ee) / cc, 0.0), 0.0, 1.0)
        # The point of the first segment nearest the clamped one of the second.
        s = np.clip(np.where(aa > 0.0, (bb * t - dd) / aa, 0.0), 0.0, 1.0)
    gap = w + s[..., None] * d - t[..., None] * e
    return np.linalg.norm(gap, axis=-1), s
