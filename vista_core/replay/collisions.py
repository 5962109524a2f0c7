"""Self-collision distances over an embodiment's designated pairs, per state.

Distances in metres (negative = penetration), from ``mj_geomDistance`` on the collision geometry.
:class:`PairDistances` resolves exactly every pair that can be closer than ``reach`` and skips the
rest with a conservative lower bound on each pair's distance, from the motion since the pair was
last resolved: a geom whose centre moved by ``Δc`` and which turned by ``θ`` moved none of its
points (all within its bounding radius ``r``, ``geom_rbound``) by more than
``|Δc| + 2 r sin(θ/2)``, and ``2 sin(θ/2) = ||ΔR||_F / √2`` for rotation matrices. With the
odometer ``o_g = Σ_calls (|Δc| + 2 r sin(θ/2))`` of each geom,

    d_now ≥ d_then - (o_a + o_b - (o_a + o_b)_then),

so a pair is queried again only once its geoms have moved by more than ``d_then - reach`` between
them. A skipped pair is therefore provably farther than ``reach``: the result equals querying every
pair, for a fraction of the queries (a replay moves a few millimetres per tick; pairs farther than
``reach + slack`` are recorded at that cap, still a valid bound).
"""

from __future__ import annotations

import contextlib

import mujoco
import numpy as np

from vista_core.embodiment import Embodiment


class PairDistances:
    """Exact distances of the pairs ``pairs`` (geom ids, shape (P, 2)) that may be within ``reach``.

    Call :meth:`query` for successive states of one ``MjData`` (geom poses from its last
    kinematics pass). ``PairDistances.exhaustive = True`` queries every pair every call (the
    reference the benchmark checks the skipping against)."""

    exhaustive = False

    @classmethod
    @contextlib.contextmanager
    def every_pair(cls):
        """Within: every pair is queried every call, by every instance (the reference the skipping
        is checked against)."""
        before, cls.exhaustive = cls.exhaustive, True
        try:
            yield
        finally:
            cls.exhaustive = before

    def __init__(self, model: mujoco.MjModel, pairs: np.ndarray, reach: float, slack: float = 0.2):
        self.m = model
        self.pairs = np.asarray(pairs, dtype=int).reshape(-1, 2)
        self.reach, self.cap = float(reach), float(reach) + float(slack)
        self.geoms, inv = np.unique(self.pairs, return_inverse=True)
        inv = inv.reshape(-1, 2)
        self.ia, self.ib = inv[:, 0].copy(), inv[:, 1].copy()
        self.ga, self.gb = self.pairs[:, 0].tolist(), self.pairs[:, 1].tolist()
        self._r_rot = model.geom_rbound[self.geoms] * 0.70711  # r / √2, rounded up
        self._pose: np.ndarray | None = None
        self.odometer = np.zeros(len(self.geoms))  # accumulated motion bound per geom (m)
        # a pair is queried again once odometer[a] + odometer[b] reaches its budget
        self.budget = np.full(len(self.pairs), -np.inf)
        self.fromto = np.zeros((len(self.pairs), 6))
        self._ft = np.zeros(6)
        self.resolved = 0  # distance queries made (for benchmarks)

    def query(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """(pair indices, distances) of every pair closer than ``reach`` in ``data``'s state; the
        witness points of pair ``i`` are ``self.fromto[i]``."""
        if not len(self.pairs):
            return np.zeros(0, int), np.zeros(0)
        pose = np.concatenate([data.geom_xpos[self.geoms], data.geom_xmat[self.geoms]], axis=1)  # (G, 3 + 9)
        if self._pose is not None:
            dp = pose - self._pose
            dp *= dp
            self.odometer += np.sqrt(dp[:, :3].sum(1)) + self._r_rot * np.sqrt(dp[:, 3:].sum(1))
        self._pose = pose
        odo = self.odometer[self.ia] + self.odometer[self.ib]
        todo = range(len(self.pairs)) if self.exhaustive else np.flatnonzero(odo >= self.budget).tolist()
        out_i, out_d = [], []
        m, ga, gb, cap, ft, reach = self.m, self.ga, self.gb, self.cap, self._ft, self.reach
        budget, fromto = self.budget, self.fromto
        for k in todo:
            # beyond ``cap`` the query returns ``cap``: still a valid lower bound
            dist = mujoco.mj_geomDistance(m, data, ga[k], gb[k], cap, ft)
            budget[k] = odo[k] + (dist - reach)
            fromto[k] = ft
            if dist < reach:
                out_i.append(k)
                out_d.append(dist)
        self.resolved += len(todo)
        return np.asarray(out_i, int), np.asarray(out_d, float)


class CollisionMonitor:
    """Minimum distance over the self-collision pairs (``cutoff``: distances beyond are reported as
    ``cutoff``)."""

    def __init__(self, emb: Embodiment, cutoff: float):
        self.cutoff = cutoff
        self.dist = PairDistances(emb.model, np.asarray(emb.collision_pairs, dtype=int).reshape(-1, 2), cutoff)

    def __call__(self, model, data) -> tuple[float, int]:
        """(minimum distance, index into the pair list or -1 beyond the cutoff)."""
        idx, d = self.dist.query(data)
        if not len(d):
            return self.cutoff, -1
        j = int(np.argmin(d))
        return float(d[j]), int(idx[j])
