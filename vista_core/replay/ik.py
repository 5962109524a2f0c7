"""Per-tick inverse kinematics with mink, solved to convergence under the robot's limits.

Each control tick (period T) iterates differential IK from the current joint targets. One
iteration solves the QP (over the driven arms' joint displacements Δq)

    min  Σ_tasks ||W (J Δq + e)||² + λ ||Δq||²
    s.t. lo ≤ Δq ≤ hi                       (joint range and the tick's velocity budget)
         G Δq ≤ h                           (collision avoidance)

with mink's tasks and limit supplying the terms: a ``FrameTask`` per driven arm on its TCP site,
a light ``PostureTask`` towards home, a clearance term, and mink's ``CollisionAvoidanceLimit``;
the QP is assembled here and solved with daqp directly (mink's ``solve_ik`` rebuilds it through
qpsolvers each call, several times slower). The bounds are

- joint range: ``0.95 (q_min - q) ≤ Δq ≤ 0.95 (q_max - q)`` (mink's ConfigurationLimit rule);
- velocity: the *total* joint motion within the tick stays inside ``[-v_max T, v_max T]``
  however many iterations it takes (``velocity_limited``; off for quasi-static sweeps). The
  variables are the driven arms' joints plus the embodiment's ``ik_joints`` (a whole-body torso,
  shared by both arms); fingers, an idle arm and other extra joints do not move.

Collision avoidance (``|Δd| ≤ 0.85 (d - d_min)`` towards each other, mink's rule with Δq as the
variable) covers every self-collision pair of the embodiment that involves a driven arm -- within
the arm as well as against the other arm, torso and base. The clearance term is a one-sided
least-squares task ``w (d_i - d_safe)`` on every such pair closer than ``d_safe`` (45 mm, where s_sr
starts to drop): a redundant arm then picks the posture that keeps its links apart instead of
whichever posture the solver happens to find, so s_sr describes the demonstration, not the solver.

Iteration stops when the position error < ``tol_pos_m`` and the rotation error < ``tol_rot_rad``
for every arm, or after ``max_iters``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from vista_core.embodiment import COLLISION_GEOM_GROUP, Embodiment


class IKParams(BaseModel):
    model_config = ConfigDict(allow_inf_nan=False)

    max_iters: int = Field(8, ge=1)
    tol_pos_m: float = Field(1e-4, gt=0)
    tol_rot_rad: float = Field(1e-3, gt=0)
    position_cost: float = Field(1.0, gt=0)
    orientation_cost: float = Field(0.3, gt=0)
    posture_cost: float = Field(1.0, ge=0, description="weight of the pull towards home in the null space (clearance = clearance_cost)")
    posture_gain: float = Field(0.05, ge=0, le=1, description="share of the posture error corrected per iteration")
    limit_cost: float = Field(20.0, ge=0, description="null-space push away from joint limits within 15 % of the range")
    damping: float = Field(1e-4, ge=0)
    collision_avoidance: bool = True
    collision_min_distance_m: float = Field(0.01, ge=0)
    collision_detection_m: float = Field(0.1, gt=0)
    clearance_m: float = Field(0.045, ge=0, description="pairs closer than this are pushed apart (0 = off)")
    clearance_cost: float = Field(100.0, ge=0, description="weight of the clearance term in the null space (m^-2 against rad^-2)")


@dataclass
class IKResult:
    q: np.ndarray
    iterations: int
    converged: bool
    pos_err_m: dict[str, float]
    rot_err_rad: dict[str, float]


class TickIK:
    """IK state for one replay: call :meth:`solve` once per control tick.

    ``home_qpos`` (default: the embodiment's home) is the posture target; ``velocity_limited=False``
    drops the per-tick velocity budget (quasi-static use: settling, sweeps, screening).
    """

    def __init__(self, emb: Embodiment, arms: list[str], period_s: float, params: IKParams | None = None, *,
                 velocity_limited: bool = True, home_qpos: np.ndarray | None = None):
        m = emb.model
        if m.nq != m.nv:
            raise ValueError("replay supports hinge/slide joints only (no free or ball joints)")
        self.emb, self.arms, self.period_s = emb, list(arms), period_s
        self.p = params or IKParams()
        home = emb.home_qpos if home_qpos is None else np.asarray(home_qpos, float)
        self.config = mink.Configuration(m, home.copy())
        self.tasks = {a: mink.FrameTask(emb.spec.arms[a].ee_site, "site", position_cost=self.p.position_cost,
                                        orientation_cost=self.p.orientation_cost) for a in self.arms}
        self.home = home.copy()
        # the QP's variables: the driven arms' dofs and the embodiment's whole-body IK joints (a
        # torso); everything else holds its target
        self.dofs = np.sort(np.concatenate([emb.arms[a].dof_adr for a in self.arms] + [emb.ik_dof_adr])).astype(int)
        jid = m.dof_jntid[self.dofs]
        self.lo, self.hi = m.jnt_range[jid, 0].copy(), m.jnt_range[jid, 1].copy()
        self.limited = m.jnt_limited[jid].astype(bool)
        span = np.where(self.limited, self.hi - self.lo, 2 * np.pi)
        self._range_weight = (2 * np.pi / span) ** 2  # 1 for a full turn of range
        self.budget = emb.velocity_limit[self.dofs] * period_s if velocity_limited else np.full(len(self.dofs), np.inf)
        self.pairs = self._moving_pairs()
        self.avoidance = None
        if self.p.collision_avoidance and self.pairs:
            self.avoidance = mink.CollisionAvoidanceLimit(
                m, [([a], [b]) for a, b in self.pairs], minimum_distance_from_collisions=self.p.collision_min_distance_m,
                collision_detection_distance=self.p.collision_detection_m)
        self._pa = np.array([a for a, _ in self.pairs], int)
        self._pb = np.array([b for _, b in self.pairs], int)
        self._rsum = m.geom_rbound[self._pa] + m.geom_rbound[self._pb] if self.pairs else np.zeros(0)
        self._fromto, self._normal = np.zeros(6), np.zeros(3)
        self._jac1, self._jac2 = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        self._active = False

    def _moving_pairs(self) -> list[tuple[int, int]]:
        """The embodiment's self-collision pairs with at least one geom on a driven arm."""
        import mujoco as mj

        m, emb = self.emb.model, self.emb
        groups = emb.spec.collision.groups
        moving: set[int] = set()
        for a in self.arms:
            moving |= {mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, b) for b in groups.get(f"{a}_arm", [])}
        return [(a, b) for a, b in emb.collision_pairs
                if (m.geom_bodyid[a] in moving or m.geom_bodyid[b] in moving)
                and m.geom_group[a] == COLLISION_GEOM_GROUP and m.geom_group[b] == COLLISION_GEOM_GROUP]

    def collision_active(self) -> bool:
        """Whether the last solve ended with a collision constraint (nearly) binding."""
        return self._active

    def _clearance_rows(self, data) -> tuple[np.ndarray, np.ndarray] | None:
        """Weighted (Jacobian, error) rows of the clearance term for pairs closer than d_safe."""
        d_safe = self.p.clearance_m
        if d_safe <= 0 or self.p.clearance_cost <= 0 or not len(self.pairs):
            return None
        m = self.emb.model
        diff = data.geom_xpos[self._pa] - data.geom_xpos[self._pb]
        near = np.flatnonzero(np.sqrt(np.einsum("ij,ij->i", diff, diff)) - self._rsum < d_safe)
        rows, errs = [], []
        for k in near:
            a, b = int(self._pa[k]), int(self._pb[k])
            dist = mujoco.mj_geomDistance(m, data, a, b, d_safe, self._fromto)
            if dist >= d_safe:
                continue
            rows.append(mink.limits.collision_avoidance_limit.compute_contact_normal_jacobian(
                m, data, a, b, self._fromto, self._normal, self._jac1, self._jac2)[self.dofs])
            errs.append(dist - d_safe)
        if not rows:
            return None
        w = np.sqrt(self.p.clearance_cost)
        return w * np.asarray(rows), -w * np.asarray(errs)

    def _step(self, q_tick: np.ndarray) -> np.ndarray:
        """One iteration from the configuration's current q; returns Δq over all dofs.

        Two QPs with the same bounds and collision rows: (1) the TCP tasks (+ damping); (2) in the
        null space of (1) -- the TCP tasks' motion held as equalities -- the clearance term, a push
        away from joint limits (within 15 % of a joint's range) and the posture pull towards home. Redundancy therefore never costs tracking, and a redundant arm
        does not drift into a posture of its own (a weighted posture term either biases the TCP or
        lets the elbow wander)."""
        import daqp

        cfg = self.config
        n = len(self.dofs)
        H = np.eye(n) * self.p.damping
        c = np.zeros(n)
        mu = 0.0
        frames = []
        for t in self.tasks.values():
            wj, we, m_ = t.compute_qp_residual(cfg)
            J = wj[:, self.dofs]
            frames.append(J)
            H += J.T @ J
            c -= we @ J
            mu += m_
        H += mu * np.eye(n)
        q = cfg.q[self.dofs]
        moved = q - q_tick[self.dofs]
        lo = np.where(self.limited, 0.95 * (self.lo - q), -1e20)
        hi = np.where(self.limited, 0.95 * (self.hi - q), 1e20)
        lo = np.minimum(np.maximum(lo, -self.budget - moved), 0.0)
        hi = np.maximum(np.minimum(hi, self.budget - moved), 0.0)
        A = np.zeros((0, n))
        bu, bl = hi, lo
        self._active = False
        if self.avoidance is not None:
            G, h = self.avoidance.compute_qp_inequalities(cfg, 1.0)
            rows = np.isfinite(h)
            if rows.any():
                A = G[rows][:, self.dofs]
                bu = np.concatenate([hi, h[rows]])
                bl = np.concatenate([lo, np.full(int(rows.sum()), -1e20)])
                self._active = bool(np.any(h[rows] < 0.85 * 0.005))
        x, _, flag, _ = daqp.solve(H, c, A, bu, bl, np.zeros(len(bu), dtype=np.int32))
        dq = np.zeros(cfg.model.nv)
        if flag < 1:
            return dq
        Jf = np.vstack(frames)
        if Jf.shape[0] < n:  # redundancy: the secondary objectives in the frame tasks' null space
            # posture pull towards home, each joint weighted by 1 / its range^2 (a wide shoulder may
            # swing further than a narrow wrist)
            wq = self.p.posture_cost * self._range_weight
            H2 = np.diag(wq)
            c2 = wq * self.p.posture_gain * (q - self.home[self.dofs])
            # joints within 15 % of their range of a limit are pushed back towards the inside
            span = self.hi - self.lo
            room_lo, room_hi = q - self.lo, self.hi - q
            edge = 0.15 * span
            push = np.where(self.limited & (room_lo < edge), edge - room_lo, 0.0) - np.where(self.limited & (room_hi < edge), edge - room_hi, 0.0)
            near = push != 0.0
            if near.any():
                w = self.p.limit_cost
                H2[near, near] += w
                c2[near] -= w * self.p.posture_gain * push[near]
            clear = self._clearance_rows(cfg.data)
            if clear is not None:
                Jc, we = clear
                H2 += Jc.T @ Jc
                c2 -= we @ Jc
            H2 += 1e-9 * np.eye(n)
            target = Jf @ x
            m_eq = Jf.shape[0]
            A2 = np.vstack([Jf, A])
            bu2 = np.concatenate([bu[:n], target, bu[n:]])
            bl2 = np.concatenate([bl[:n], target, bl[n:]])
            sense = np.zeros(len(bu2), dtype=np.int32)
            sense[n:n + m_eq] = 5  # equalities
            x2, _, flag2, _ = daqp.solve(H2, c2, A2, bu2, bl2, sense)
            if flag2 >= 1:
                x = x2
        dq[self.dofs] = x
        return dq

    def solve(self, targets: dict[str, tuple[np.ndarray, np.ndarray]], q_start: np.ndarray,
              max_iters: int | None = None) -> IKResult:
        """Joint targets reaching ``targets`` (arm -> (position m, quaternion wxyz)) from ``q_start``."""
        cfg = self.config
        cfg.update(q_start)
        for a, (pos, quat) in targets.items():
            self.tasks[a].set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat), pos))
        it, converged = 0, False
        pos_err, rot_err = {}, {}
        for it in range(1, (max_iters or self.p.max_iters) + 1):
            dq = self._step(q_start)
            cfg.integrate_inplace(dq, 1.0)
            for a in targets:
                e = self.tasks[a].compute_error(cfg)
                pos_err[a], rot_err[a] = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
            if all(pos_err[a] < self.p.tol_pos_m and rot_err[a] < self.p.tol_rot_rad for a in targets):
                converged = True
                break
        return IKResult(cfg.q.copy(), it, converged, pos_err, rot_err)
