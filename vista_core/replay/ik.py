"""Per-tick inverse kinematics with mink, solved to convergence under the robot's limits.

Each control tick (period T) iterates differential IK from the current joint targets. One
iteration solves the QP (over the driven arms' joint displacements Δq)

    min  Σ_tasks ||W (J Δq + e)||² + λ ||Δq||²
    s.t. lo ≤ Δq ≤ hi                       (joint range and the tick's velocity budget)
         G Δq ≤ h                           (collision avoidance)

with mink's ``FrameTask`` per driven arm on its TCP site as the objective and mink's
``CollisionAvoidanceLimit`` rule (with mink's contact-normal Jacobian) as the constraint; the QP is
assembled here and solved with daqp directly (mink's ``solve_ik`` rebuilds it through qpsolvers
each call, several times slower), and one distance pass per iteration serves both the avoidance
constraint and the clearance term. The bounds are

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

import math
from dataclasses import dataclass

import daqp
import mink
import mujoco
import numpy as np

from vista_core.embodiment import COLLISION_GEOM_GROUP, Embodiment
from vista_core.replay.collisions import PairDistances
from vista_core.settings import Settings, setting


class IKParams(Settings):
    max_iters: int = setting(8, ge=1)
    tol_pos_m: float = setting(1e-4, gt=0)
    tol_rot_rad: float = setting(1e-3, gt=0)
    position_cost: float = setting(1.0, gt=0)
    orientation_cost: float = setting(0.3, gt=0)
    posture_cost: float = setting(1.0, ge=0, description="weight of the pull towards home in the null space (clearance = clearance_cost)")
    posture_gain: float = setting(0.05, ge=0, le=1, description="share of the posture error corrected per iteration")
    limit_cost: float = setting(20.0, ge=0, description="null-space push away from joint limits within 15 % of the range")
    damping: float = setting(1e-4, ge=0)
    collision_avoidance: bool = True
    collision_min_distance_m: float = setting(0.01, ge=0)
    collision_detection_m: float = setting(0.1, gt=0)
    clearance_m: float = setting(0.045, ge=0, description="pairs closer than this are pushed apart (0 = off)")
    clearance_cost: float = setting(100.0, ge=0, description="weight of the clearance term in the null space (m^-2 against rad^-2)")


class Kinematics(mink.Configuration):
    """mink's ``Configuration`` of the IK (``q``: the model's qpos, rad for hinges, m for slides):
    forward kinematics and the CoM frames site Jacobians need, plus the equality constraints' rows
    where the model has any (a coupled gripper)."""

    def __init__(self, model: mujoco.MjModel, q: np.ndarray):
        super().__init__(model, q)

    @property
    def q(self) -> np.ndarray:
        """The current configuration (a view: copy it to keep it)."""
        return self.data.qpos

    def update(self, q: np.ndarray | None = None) -> None:
        if q is not None:
            self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        if self.model.neq > 0:
            mujoco.mj_makeConstraint(self.model, self.data)

    def integrate_inplace(self, velocity: np.ndarray, dt: float) -> None:
        """``q <- q ⊕ velocity dt`` (MuJoCo's ``mj_integratePos``), then the kinematics again."""
        mujoco.mj_integratePos(self.model, self.data.qpos, velocity, dt)
        self.update()


def _normal_jacobian(m: mujoco.MjModel, d: mujoco.MjData, g1: int, g2: int, fromto: np.ndarray,
                     normal: np.ndarray, jac1: np.ndarray, jac2: np.ndarray) -> np.ndarray:
    """``∂d/∂q = n^T (J_2 - J_1)``: the pair's distance gradient (nv,) from the translational
    Jacobians at the witness points ``fromto`` (m, world frame) along the unit normal ``n`` from the
    first point to the second (mink's ``compute_contact_normal_jacobian``)."""
    normal[:] = fromto[3:] - fromto[:3]
    mujoco.mju_normalize3(normal)
    mujoco.mj_jac(m, d, jac2, None, fromto[3:], m.geom_bodyid[g2])
    mujoco.mj_jac(m, d, jac1, None, fromto[:3], m.geom_bodyid[g1])
    jac2 -= jac1
    return normal @ jac2


class _FrameTask:
    """mink's ``FrameTask`` on a site (gain 1, no LM damping), evaluated over the QP's dofs only:

    ``e = log(T_bt)`` (the body twist from the frame to the target), ``J = -jlog(T_tb) A_fw J_site``
    (mink's ``compute_error`` and ``compute_jacobian``), weighted by the position / orientation
    costs (m^-1, rad^-1) as in mink's ``compute_qp_objective``."""

    def __init__(self, model: mujoco.MjModel, site: str, position_cost: float, orientation_cost: float):
        self.task = mink.FrameTask(site, "site", position_cost=position_cost, orientation_cost=orientation_cost,
                                   gain=1.0, lm_damping=0.0)
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)  # for the compiled loop
        self.cost = self.task.cost

    def set_target(self, pos: np.ndarray, quat_wxyz: np.ndarray) -> None:
        """The target pose: ``pos`` (m, world) and ``quat_wxyz`` (unit quaternion, world)."""
        self.task.set_target(mink.SE3(np.concatenate([quat_wxyz, pos])))

    def residual(self, cfg: Kinematics, dofs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(weighted Jacobian over ``dofs`` (6, len(dofs)), weighted error (6,)): the QP minimises
        ``||J Δq - e||²``."""
        J = self.task.compute_jacobian(cfg)[:, dofs]
        return self.cost[:, None] * J, self.cost * -self.task.compute_error(cfg)

    def error(self, cfg: Kinematics) -> np.ndarray:
        """The task error (6,): translation (m) and rotation (rad) parts of ``log(T_bt)``."""
        return self.task.compute_error(cfg)


@dataclass
class IKResult:
    q: np.ndarray
    iterations: int
    converged: bool
    pos_err_m: dict[str, float]
    rot_err_rad: dict[str, float]


def _native_twin(ik: "TickIK"):
    """The compiled twin of ``ik`` (None: the Python iterations run)."""
    from vista_core.replay import native

    lib = native.library()
    if lib is None or len(ik.tasks) > 4:
        return None
    return native.NativeIK(lib, ik)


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
        self.config = Kinematics(m, home.copy())
        self.tasks = {a: _FrameTask(m, emb.spec.arms[a].ee_site, self.p.position_cost, self.p.orientation_cost) for a in self.arms}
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
        self._reach = max(self.p.collision_detection_m if self.p.collision_avoidance else 0.0,
                          self.p.clearance_m if self.p.clearance_cost > 0 else 0.0)
        self._dist = PairDistances(m, np.asarray(self.pairs, int).reshape(-1, 2), self._reach) if self._reach > 0 else None
        self._normal = np.zeros(3)
        self._jac1, self._jac2 = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        self._active = False
        # constant parts of the QPs
        n = len(self.dofs)
        self._H1 = np.eye(n) * self.p.damping
        self._eye = np.eye(n)
        self._lo_lim = np.where(self.limited, 0.95 * self.lo, -1e20)  # 0.95 (q_min - q) = _lo_lim - 0.95 q
        self._hi_lim = np.where(self.limited, 0.95 * self.hi, 1e20)
        self._wq = self.p.posture_cost * self._range_weight
        self._H2 = np.diag(self._wq) + 1e-9 * np.eye(n)
        self._edge = np.where(self.limited, 0.15 * (self.hi - self.lo), -np.inf)  # no push for unlimited joints
        self._home_dofs = self.home[self.dofs]
        self._free = np.full(len(self.pairs), -1e20)  # no lower bound on a collision row
        self._ineq = np.zeros(n + len(self.pairs), dtype=np.int32)  # daqp: every row an inequality
        self._senses: dict[tuple[int, int], np.ndarray] = {}
        self.native = _native_twin(self)

    def _sense(self, n_eq: int, rows: int) -> np.ndarray:
        """daqp row kinds of the null-space QP: bounds, ``n_eq`` equalities (5), inequalities."""
        key = (n_eq, rows)
        if key not in self._senses:
            sense = np.zeros(rows, dtype=np.int32)
            n = len(self.dofs)
            sense[n:n + n_eq] = 5
            self._senses[key] = sense
        return self._senses[key]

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
        return self.native.collision_active() if self.native is not None else self._active

    def near_pairs(self, data) -> tuple[np.ndarray, np.ndarray]:
        """Distances (m) and distance gradients ``∂d/∂q`` (rows, over the QP's dofs) of every moving
        pair closer than what the avoidance or clearance term looks at -- one distance pass serves
        both (:class:`~vista_core.replay.collisions.PairDistances`: pairs provably farther are not
        queried)."""
        n = len(self.dofs)
        if self._dist is None:
            return np.zeros(0), np.zeros((0, n))
        idx, dists = self._dist.query(data)
        if not len(idx):
            return dists, np.zeros((0, n))
        m = self.emb.model
        grads = np.empty((len(idx), n))
        ft = self._dist.fromto
        for r, k in enumerate(idx.tolist()):  # the gradient of the distance: n^T (J_b - J_a) at the witness points
            a, b = self._dist.ga[k], self._dist.gb[k]
            grads[r] = _normal_jacobian(m, data, a, b, ft[k], self._normal, self._jac1, self._jac2)[self.dofs]
        return dists, grads

    def _step(self, q_tick: np.ndarray) -> np.ndarray:
        """One iteration from the configuration's current q; returns Δq over all dofs.

        Two QPs with the same bounds and collision rows: (1) the TCP tasks (+ damping); (2) in the
        null space of (1) -- the TCP tasks' motion held as equalities -- the clearance term, a push
        away from joint limits (within 15 % of a joint's range) and the posture pull towards home.
        Redundancy therefore never costs tracking, and a redundant arm does not drift into a posture
        of its own (a weighted posture term either biases the TCP or lets the elbow wander)."""
        cfg, p, dofs = self.config, self.p, self.dofs
        n = len(dofs)
        res = [t.residual(cfg, dofs) for t in self.tasks.values()]
        Jf = np.concatenate([r[0] for r in res])  # weighted frame-task Jacobians, stacked
        H = self._H1 + Jf.T @ Jf
        c = -(np.concatenate([r[1] for r in res]) @ Jf)
        q = cfg.q[dofs]
        moved = q - q_tick[dofs]
        lo = np.minimum(np.maximum(self._lo_lim - 0.95 * q, -self.budget - moved), 0.0)
        hi = np.maximum(np.minimum(self._hi_lim - 0.95 * q, self.budget - moved), 0.0)
        A, bu, bl = np.zeros((0, n)), hi, lo
        self._active = False
        dists, grads = self.near_pairs(cfg.data)
        if p.collision_avoidance and len(dists):
            # mink's CollisionAvoidanceLimit rule with Δq as the variable: a pair within the detection
            # distance may approach by at most 0.85 (d - d_min) per step, one beyond d_min not at all
            keep = dists < p.collision_detection_m
            if keep.any():
                d = dists[keep]
                dmin = p.collision_min_distance_m
                A = np.copysign(1.0, -d)[:, None] * grads[keep]
                h = np.where(d > dmin, 0.85 * (d - dmin), 0.0)
                bu = np.concatenate([hi, h])
                bl = np.concatenate([lo, self._free[:len(h)]])
                self._active = bool((h < 0.85 * 0.005).any())
        x, _, flag, _ = daqp.solve(H, c, A, bu, bl, self._ineq[:len(bu)])
        dq = np.zeros(cfg.model.nv)
        if flag < 1:
            return dq
        if Jf.shape[0] < n:  # redundancy: the secondary objectives in the frame tasks' null space
            # posture pull towards home, each joint weighted by 1 / its range^2 (a wide shoulder may
            # swing further than a narrow wrist)
            H2 = self._H2.copy()
            c2 = self._wq * p.posture_gain * (q - self._home_dofs)
            # joints within 15 % of their range of a limit are pushed back towards the inside
            room_lo, room_hi = q - self.lo, self.hi - q
            push = np.where(room_lo < self._edge, self._edge - room_lo, 0.0) - np.where(room_hi < self._edge, self._edge - room_hi, 0.0)
            near = push != 0.0
            if near.any():
                H2[near, near] += p.limit_cost
                c2[near] -= p.limit_cost * p.posture_gain * push[near]
            if p.clearance_cost > 0 and len(dists):
                close = dists < p.clearance_m
                if close.any():  # one-sided: pairs closer than d_safe pushed apart, w (d - d_safe) -> 0
                    w = np.sqrt(p.clearance_cost)
                    Jc = w * grads[close]
                    H2 += Jc.T @ Jc
                    c2 += w * (dists[close] - p.clearance_m) @ Jc
            target = Jf @ x
            A2 = np.concatenate([Jf, A])
            bu2 = np.concatenate([bu[:n], target, bu[n:]])
            bl2 = np.concatenate([bl[:n], target, bl[n:]])
            x2, _, flag2, _ = daqp.solve(H2, c2, A2, bu2, bl2, self._sense(len(target), len(bu2)))
            if flag2 >= 1:
                x = x2
        dq[dofs] = x
        return dq

    def solve(self, targets: dict[str, tuple[np.ndarray, np.ndarray]], q_start: np.ndarray,
              max_iters: int | None = None) -> IKResult:
        """Joint targets reaching ``targets`` (arm -> (position m, quaternion wxyz)) from ``q_start``
        (in C when the compiled loop is available: :mod:`vista_core.replay.native`)."""
        if self.native is not None:
            return IKResult(*self.native.solve(targets, q_start, max_iters or self.p.max_iters))
        cfg = self.config
        cfg.update(q_start)
        for a, (pos, quat) in targets.items():
            self.tasks[a].set_target(pos, quat)
        it, converged = 0, False
        pos_err, rot_err = {}, {}
        tol_p, tol_r = self.p.tol_pos_m, self.p.tol_rot_rad
        for it in range(1, (max_iters or self.p.max_iters) + 1):
            cfg.integrate_inplace(self._step(q_start), 1.0)
            converged = True
            for a in targets:
                e = self.tasks[a].error(cfg)
                pos_err[a], rot_err[a] = math.sqrt(e[:3] @ e[:3]), math.sqrt(e[3:] @ e[3:])
                converged = converged and pos_err[a] < tol_p and rot_err[a] < tol_r
            if converged:
                break
        return IKResult(cfg.q.copy(), it, converged, pos_err, rot_err)
