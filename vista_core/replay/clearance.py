"""The best self-collision clearance a posture can reach at one tick with the TCPs pinned.

A redundant arm can follow one TCP path with many postures; s_sr should describe the
demonstration, not the posture the solver happened to pick. :func:`best_clearance` answers, at one
control tick, how far apart the closest link pair can be held:

    max_q  min_i d_i(q)
    s.t.   TCP_a(q) = TCP_a(q_at)          every driven arm's reached pose, held
           |q - q_prev| <= v_max T         the joints' velocity budget from the previous tick
           q_min <= q <= q_max             the joint ranges

solved by sequential linear programming on the replay's own model: each iteration linearises the
pair distances (``d_i + ∂d_i/∂q Δq``, the same distance gradients the IK's collision rows use) and
the TCP tasks (``J Δq = -e``, equalities), maximises the slack ``t <= d_i + ∂d_i/∂q Δq`` with a
small step penalty inside a trust region, and stops when the minimum distance gains < 0.1 mm.
The starting posture ``q_at`` is feasible, so the answer is never below its own clearance.
Distances are resolved up to the IK's detection distance (0.1 m); beyond it a pair counts as 0.1 m.
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import mujoco
import numpy as np

from vista_core.embodiment import Embodiment
from vista_core.replay.collisions import CollisionMonitor
from vista_core.replay.ik import IKParams, TickIK

#: per-iteration trust region (rad or m per joint) and the iteration cap
STEP = 0.05
MAX_ITERS = 60


@dataclass
class Clearance:
    """``best_m``: the largest minimum pair distance found (m); ``start_m``: the starting posture's;
    ``pair``: the closest pair at the best posture; ``tcp_err_m``: how far its TCPs drifted from
    the pinned poses (m, worst arm); ``q``: the best posture."""

    best_m: float
    start_m: float
    pair: tuple[str, str] | None
    tcp_err_m: float
    q: np.ndarray


def best_clearance(emb: Embodiment, arms: list[str], q_prev: np.ndarray, q_at: np.ndarray, period_s: float,
                   params: IKParams | None = None, max_iters: int = MAX_ITERS) -> Clearance:
    """The best clearance at a tick whose posture was ``q_at`` after ``q_prev`` (see module doc)."""
    ik = TickIK(emb, arms, period_s, params)
    m = emb.model
    cfg = ik.config
    dofs = ik.dofs
    n = len(dofs)
    monitor = CollisionMonitor(emb, ik.p.collision_detection_m)
    cfg.update(np.asarray(q_at, float))
    sites = {a: emb.arms[a].ee_site_id for a in arms}
    for a in arms:  # pin each TCP at its pose in q_at
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, cfg.data.site_xmat[sites[a]])
        ik.tasks[a].set_target(cfg.data.site_xpos[sites[a]].copy(), quat)
    budget_lo = np.asarray(q_prev, float)[dofs] - ik.budget
    budget_hi = np.asarray(q_prev, float)[dofs] + ik.budget
    lo_lim = np.where(ik.limited, ik.lo, -np.inf)
    hi_lim = np.where(ik.limited, ik.hi, np.inf)

    d = mujoco.MjData(m)

    def clearance(q: np.ndarray) -> tuple[float, tuple[str, str] | None]:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        dist, idx = monitor(m, d)
        pair = emb.pair_names(tuple(emb.collision_pairs[idx])) if idx >= 0 else None
        return min(float(dist), ik.p.collision_detection_m), pair

    start_m, start_pair = clearance(cfg.q)
    best = (start_m, start_pair, cfg.q.copy())
    H = np.diag(np.r_[np.full(n, 1e-2), 1e-6])
    f = np.r_[np.zeros(n), -1.0]
    stalled = 0
    for _ in range(max_iters):
        q = cfg.q[dofs]
        dists, grads = ik.near_pairs(cfg.data)
        if not len(dists):
            break
        res = [ik.tasks[a].residual(cfg, dofs) for a in arms]
        Jf = np.concatenate([r[0] for r in res])
        ef = np.concatenate([r[1] for r in res])
        lo = np.maximum(np.maximum(budget_lo, lo_lim) - q, -STEP)
        hi = np.minimum(np.minimum(budget_hi, hi_lim) - q, STEP)
        lo = np.minimum(lo, 0.0)
        hi = np.maximum(hi, 0.0)
        t_cap = ik.p.collision_detection_m
        # rows: the TCP equalities (J Δq = e), then t - ∂d/∂q Δq <= d for every near pair
        A = np.vstack([np.hstack([Jf, np.zeros((len(ef), 1))]), np.hstack([-grads, np.ones((len(dists), 1))])])
        bu = np.r_[hi, t_cap, ef, dists]
        bl = np.r_[lo, -1.0, ef, np.full(len(dists), -1e20)]
        sense = np.zeros(len(bu), dtype=np.int32)
        sense[n + 1:n + 1 + len(ef)] = 5
        x, _, flag, _ = daqp.solve(H, f, A, bu, bl, sense)
        if flag < 1:
            break
        dq = np.zeros(m.nv)
        dq[dofs] = x[:n]
        cfg.integrate_inplace(dq, 1.0)
        got, pair = clearance(cfg.q)
        if got > best[0] + 1e-4:
            best, stalled = (got, pair, cfg.q.copy()), 0
        else:
            stalled += 1
            if stalled >= 3:  # three iterations without 0.1 mm gained
                break
    best_m, pair, q_best = best
    cfg.update(q_best)
    tcp_err = max(float(np.linalg.norm(ik.tasks[a].error(cfg)[:3])) for a in arms)
    return Clearance(best_m, start_m, pair, tcp_err, q_best)
