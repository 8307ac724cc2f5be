"""The clearances of many reach candidates at once, for the planner's search.

The reference, ``ClearanceModel.clearance``, measures every sphere of the arm model against
every box at every sample of a path: 41 × 254 × 6 distances a candidate. The search
(``core.arm.reach_search``) rejects most candidates, and a rejection needs one sphere closer
than the limit (a *witness*); only a candidate that may pass needs its smallest distance.

Here each line of spheres is cut into chunks of a few neighbours, each chunk bounded by its
middle sphere: a box's signed distance is 1-Lipschitz, so if the middle sphere is d from a
box, every member is at least d − ρ from it (ρ the farthest member's offset), and d itself
is a member's distance (an upper bound of the smallest). Per path sample and chunk, the box
around all the target's boxes prunes first, then each box; only the chunks whose bound
reaches below the candidate's best upper bound are measured sphere by sphere. The same
spheres, boxes and formulas as the reference, so a distance differs from the reference's
only by rounding (summation order, ~1e-15 m); the callers decide with a margin above that
and leave the cases within it to the reference.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from capturekit.core.arm.clearance import Box, Clearance, ClearanceModel
from capturekit.core.spatial.frames import FloatArray, invert_transform

IntArray = NDArray[np.int_]

Poses = Callable[[IntArray, IntArray], FloatArray]
"""(candidates (k,), samples (s,)) → the target's pose in the base frame there, (k, s, 4, 4)."""


class Bound(enum.Enum):
    """What a screened distance is."""

    EXACT = "exact"  # the smallest distance (to rounding)
    BELOW = "below"  # an upper bound below the limit: some sphere is closer than it
    UNKNOWN = "unknown"  # beyond what the screen prunes to: ask the reference
    NOT_MEASURED = "not measured"  # (the base of a candidate that fails on the target)


@dataclass(frozen=True)
class ScreenResult:
    """Per candidate: the smallest distance from the target (boxes of the target) and from
    the base, each with what it is (``Bound``; NaN where not measured)."""

    target_m: FloatArray
    target_bound: tuple[Bound, ...]
    base_m: FloatArray
    base_bound: tuple[Bound, ...]


def _sdf(points: FloatArray, box: Box) -> FloatArray:
    """Signed distance of points (3, n) — components first — in the box's parent frame to
    the box (the reference's ``_box_distance``)."""
    R, t = box.T_parent_from_box[:3, :3], box.T_parent_from_box[:3, 3]
    L = np.abs(R.T @ (points - t[:, None])) - box.half[:, None]
    return _sdf_local(L[0], L[1], L[2])


def _sdf_local(lx: FloatArray, ly: FloatArray, lz: FloatArray) -> FloatArray:
    """The signed distance from a box's local |coordinates| − half sizes."""
    ox, oy, oz = np.maximum(lx, 0.0), np.maximum(ly, 0.0), np.maximum(lz, 0.0)
    out: FloatArray = np.sqrt(ox * ox + oy * oy + oz * oz) + np.minimum(
        np.maximum(np.maximum(lx, ly), lz), 0.0
    )
    return out


def _sdf_aligned(X: FloatArray, box: Box) -> FloatArray:
    """Signed distance of points (3, ...) to an axis-aligned box (``box``'s rotation is I)."""
    c, h = box.T_parent_from_box[:3, 3], box.half
    return _sdf_local(
        np.abs(X[0] - c[0]) - h[0], np.abs(X[1] - c[1]) - h[1], np.abs(X[2] - c[2]) - h[2]
    )


@dataclass(frozen=True)
class _Chunks:
    """Chunks of neighbouring spheres on one capsule: middle sphere, members (padded with
    the middle one), link, radius and the farthest member's offset from the middle."""

    rep: IntArray  # (H,) sphere index
    members: IntArray  # (H, K)
    link: IntArray  # (H,)
    radius: FloatArray  # (H,)
    rho: FloatArray  # (H,)

    @classmethod
    def of(cls, model: ClearanceModel, spheres_per_chunk: int, links: range) -> _Chunks:
        sp = model.spheres
        rep, members = [], []
        for cap in np.unique(sp.capsule[np.isin(sp.link, list(links))]).tolist():
            idx = np.flatnonzero(sp.capsule == cap).tolist()
            n_parts = -(-len(idx) // spheres_per_chunk)
            size, extra = divmod(len(idx), n_parts)  # as np.array_split: the first get one more
            start = 0
            for k in range(n_parts):
                part = idx[start : start + size + (k < extra)]
                start += len(part)
                mid = part[len(part) // 2]
                rep.append(mid)
                members.append(part + [mid] * (spheres_per_chunk - len(part)))
        rep_a = np.array(rep)
        members_a = np.array(members)
        offsets = sp.centres_in_link[members_a] - sp.centres_in_link[rep_a][:, None, :]
        return cls(
            rep=rep_a,
            members=members_a,
            link=sp.link[rep_a].copy(),
            radius=sp.radii[rep_a].copy(),
            rho=np.sqrt((offsets * offsets).sum(axis=2)).max(axis=1),
        )

    @classmethod
    def singles(cls, model: ClearanceModel, links: range) -> _Chunks:
        """Every sphere its own chunk (for measuring them all)."""
        sp = model.spheres
        idx = np.flatnonzero(np.isin(sp.link, list(links)))
        return cls(idx, idx[:, None], sp.link[idx].copy(), sp.radii[idx].copy(), np.zeros(len(idx)))


def _target_hull(boxes: list[Box]) -> Box:
    """The axis-aligned box (target frame) around all the target's boxes."""
    corners = []
    for b in boxes:
        signs = np.array(np.meshgrid([-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0])).reshape(3, -1).T
        local = signs * b.half
        corners.append(local @ b.T_parent_from_box[:3, :3].T + b.T_parent_from_box[:3, 3])
    pts = np.vstack(corners)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    T = np.eye(4)
    T[:3, 3] = 0.5 * (lo + hi)
    return Box("target hull", T, 0.5 * (hi - lo) + 1e-9)


class ClearanceScreen:
    """The clearance decisions of many candidates at once (module docstring).

    ``prune_m``: chunks farther than this from the box around the target are not measured;
    a candidate whose smallest target distance is beyond it comes back ``UNKNOWN`` (reach
    candidates end at the pre-grasp pose, 0.1–0.2 m from the target). ``first_every``: the
    first pass looks for witnesses at every so many samples (and the last), the second at
    all samples of the candidates still without one.
    """

    def __init__(
        self,
        model: ClearanceModel,
        spheres_per_chunk: int = 8,
        prune_m: float = 0.3,
        first_every: int = 4,
    ) -> None:
        self.model = model
        self.arm = model.arm
        self.prune_m = float(prune_m)
        self.first_every = int(first_every)
        self._sp = model.spheres
        self._target = _Chunks.of(model, spheres_per_chunk, range(6))
        self._base = _Chunks.of(model, spheres_per_chunk, range(1, 6))  # as the reference
        self._every = _Chunks.singles(model, range(6))
        self._every_base = _Chunks.singles(model, range(1, 6))
        self._boxes = model.target_boxes
        self._hull = _target_hull(model.target_boxes)

    # ---- positions -----------------------------------------------------------------------

    def _frames(
        self, q: FloatArray, T_base_from_target: FloatArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """(R (M, 6, 3, 3), t (M, 6, 3)): each link's frame for joint rows (M, 6), in the base
        frame, or in the target's if its pose per row (M, 4, 4) is given."""
        Ts = self.arm.link_transforms_batch(q)
        R, t = Ts[..., :3, :3], Ts[..., :3, 3]
        if T_base_from_target is None:
            return R, t
        T_tb = invert_transform(T_base_from_target)
        Rf, tf = T_tb[:, None, :3, :3], T_tb[:, None, :3, 3]
        R_out = Rf[..., :, 0, None] * R[..., 0, None, :]
        R_out += Rf[..., :, 1, None] * R[..., 1, None, :]
        R_out += Rf[..., :, 2, None] * R[..., 2, None, :]
        t_out = Rf[..., :, 0] * t[..., 0, None] + Rf[..., :, 1] * t[..., 1, None]
        t_out += Rf[..., :, 2] * t[..., 2, None] + tf
        return R_out, t_out

    def _reps(self, R: FloatArray, t: FloatArray, chunks: _Chunks) -> FloatArray:
        """(3, M, H): the chunks' middle spheres for each row of the link frames."""
        M = R.shape[0]
        out = np.empty((3, M, len(chunks.rep)))
        for lk in np.unique(chunks.link).tolist():
            h = np.flatnonzero(chunks.link == lk)
            local = self._sp.centres_in_link[chunks.rep[h]]  # (H_l, 3)
            P = (R[:, lk].reshape(M * 3, 3) @ local.T).reshape(M, 3, len(h))
            out[:, :, h] = (P + t[:, lk, :, None]).transpose(1, 0, 2)
        return out

    def _members(
        self, R: FloatArray, t: FloatArray, rows: IntArray, chunks: _Chunks, h: IntArray
    ) -> FloatArray:
        """(3, P, K): every sphere of chunks ``h`` (P,) at rows ``rows`` (P,)."""
        link = chunks.link[h]
        local = self._sp.centres_in_link[chunks.members[h]]  # (P, K, 3)
        out: FloatArray = (
            np.einsum("pij,pkj->ipk", R[rows, link], local) + t[rows, link].T[:, :, None]
        )
        return out

    # ---- the screen -----------------------------------------------------------------------

    def screen(
        self,
        q: FloatArray,
        poses: Poses,
        target_limit_m: float,
        base_limit_m: float,
        margin_m: float = 1e-9,
    ) -> ScreenResult:
        """Candidates' paths ``q`` (n, S, 6), the target's pose in the base frame at their
        samples from ``poses`` (only those the screen needs): their smallest distances from
        the target and from the base (the base only where the target's may reach
        ``target_limit_m``). A distance below its limit by more than ``margin_m`` may be a
        bound (``BELOW``); the others are exact."""
        n, S = q.shape[:2]
        witness = target_limit_m - margin_m
        target = np.full(n, np.nan)
        t_bound = [Bound.BELOW] * n
        every, first = np.arange(n), np.unique(np.r_[np.arange(0, S, self.first_every), S - 1])
        ub = self._witnesses(q[:, first], poses(every, first), witness)
        rest = np.flatnonzero(~(ub < witness))
        target[ub < witness] = ub[ub < witness]
        if rest.size:
            T_bt = poses(rest, np.arange(S))
            R, t = self._frames(q[rest].reshape(-1, 6), T_bt.reshape(-1, 4, 4))
            d, bounds = self._target_distances(R, t, rest.size, S, witness, margin_m)
            target[rest] = d
            for k, c in enumerate(rest.tolist()):
                t_bound[c] = bounds[k]
        need = np.array([b is Bound.EXACT and d >= witness
                         for b, d in zip(t_bound, target.tolist(), strict=True)])  # fmt: skip
        base = np.full(n, np.nan)
        b_bound = [Bound.NOT_MEASURED] * n
        if need.any():
            sel = np.flatnonzero(need)
            R, t = self._frames(q[sel].reshape(-1, 6), None)
            d, bounds = self._base_distances(R, t, sel.size, S, base_limit_m - margin_m, margin_m)
            base[sel] = d
            for k, c in enumerate(sel.tolist()):
                b_bound[c] = bounds[k]
        return ScreenResult(target, tuple(t_bound), base, tuple(b_bound))

    def _witnesses(
        self, q: FloatArray, T_base_from_target: FloatArray, witness_m: float
    ) -> FloatArray:
        """Per candidate the smallest middle-sphere distance from the target among the chunks
        near it (an upper bound of its smallest distance; ∞ where none is near)."""
        n, S = q.shape[:2]
        R, t = self._frames(q.reshape(-1, 6), T_base_from_target.reshape(-1, 4, 4))
        ch = self._target
        X = self._reps(R, t, ch)
        lb = (_sdf_aligned(X, self._hull) - ch.rho) - ch.radius
        rows, h = np.nonzero(lb < witness_m)
        ub = np.full(n, np.inf)
        if rows.size:
            Xi = X[:, rows, h]
            d = np.min([_sdf(Xi, b) for b in self._boxes], axis=0) - ch.radius[h]
            np.minimum.at(ub, rows // S, d)
        return ub

    def _target_distances(
        self, R: FloatArray, t: FloatArray, n: int, S: int, witness_m: float, margin_m: float
    ) -> tuple[FloatArray, list[Bound]]:
        """Smallest target distance per candidate, link frames (R, t) in the target frame."""
        ch = self._target
        X = self._reps(R, t, ch)  # (3, M, H)
        lb = (_sdf_aligned(X, self._hull) - ch.rho) - ch.radius
        rows, h = np.nonzero(lb < self.prune_m)
        Xi = X[:, rows, h]
        d = np.stack([_sdf(Xi, b) for b in self._boxes], axis=1) - ch.radius[h][:, None]
        return self._refine(d, rows, h, ch, rows // S, n, (witness_m, margin_m, self.prune_m),
                            R, t, self._boxes)  # fmt: skip

    def _base_distances(
        self, R: FloatArray, t: FloatArray, n: int, S: int, witness_m: float, margin_m: float
    ) -> tuple[FloatArray, list[Bound]]:
        """Smallest base distance per candidate (links 2–6), link frames in the base frame."""
        ch = self._base
        X = self._reps(R, t, ch)
        M, H = X.shape[1:]
        rows, h = np.divmod(np.arange(M * H), H)
        d = (_sdf(X.reshape(3, -1), self.model.base_box) - ch.radius[h])[:, None]
        return self._refine(d, rows, h, ch, rows // S, n, (witness_m, margin_m, np.inf),
                            R, t, [self.model.base_box])  # fmt: skip

    def _refine(
        self,
        d: FloatArray,
        rows: IntArray,
        h: IntArray,
        ch: _Chunks,
        item_cand: IntArray,
        n: int,
        limits: tuple[float, float, float],
        R: FloatArray,
        t: FloatArray,
        boxes: list[Box],
    ) -> tuple[FloatArray, list[Bound]]:
        """From the middle spheres' distances ``d`` (items, boxes) of chunks ``h`` at rows
        ``rows``: per candidate a witness below ``limits[0]``, else the exact smallest
        distance, measuring every sphere of the chunks whose bound reaches below the best
        (within ``limits[1]``); beyond ``limits[2]`` (what was pruned) it is unknown."""
        witness_m, margin_m, pruned_m = limits
        ub = np.full(n, np.inf)
        if len(rows):
            np.minimum.at(ub, item_cand, d.min(axis=1))
        below = ub < witness_m
        best = ub.copy()
        lower = d - ch.rho[h][:, None]
        open_ = (~below[item_cand])[:, None] & (lower <= ub[item_cand][:, None] + margin_m)
        for b, box in enumerate(boxes):
            sel = np.flatnonzero(open_[:, b])
            if not sel.size:
                continue
            hs = h[sel]
            P = self._members(R, t, rows[sel], ch, hs)
            dist = _sdf(P.reshape(3, -1), box).reshape(P.shape[1:]).min(axis=1) - ch.radius[hs]
            np.minimum.at(best, item_cand[sel], dist)
        bounds = [
            Bound.BELOW if bl else Bound.UNKNOWN if v >= pruned_m - margin_m else Bound.EXACT
            for bl, v in zip(below.tolist(), best.tolist(), strict=True)
        ]
        return np.where(below, ub, best), bounds

    # ---- one candidate in full -------------------------------------------------------------

    def worst(self, q: FloatArray, T_base_from_target: FloatArray) -> Clearance:
        """Every sphere at every sample of one path (S, 6), the target at (S, 4, 4): the
        smallest of each distance (``Clearance.worst_of`` of the reference, to rounding)."""
        X = self._reps(*self._frames(q, T_base_from_target), self._every).reshape(3, -1)
        r = np.tile(self._every.radius, q.shape[0])
        d_t = [float((_sdf(X, b) - r).min()) for b in self._boxes]
        g = self.model.grasped_index
        others = min(v for i, v in enumerate(d_t) if i != g)
        Xb = self._reps(*self._frames(q, None), self._every_base).reshape(3, -1)
        rb = np.tile(self._every_base.radius, q.shape[0])
        base = float((_sdf(Xb, self.model.base_box) - rb).min())
        return Clearance(min(d_t[g], others), base, d_t[g], others)
