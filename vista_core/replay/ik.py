"""Per-tick inverse kinematics with mink, solved to convergence under the robot's limits.

Each control tick (period T) iterates mink's differential IK from the current joint targets:
FrameTask per driven arm on its TCP site, a light PostureTask towards home, and the limits

- ``ConfigurationLimit``: joint position ranges;
- :class:`TickVelocityLimit`: the *total* joint motion within the tick stays inside
  ``[-v_max T, v_max T]`` however many iterations it takes (mink's own VelocityLimit bounds a
  single step only); held joints (torso, fingers) get a zero budget;
- ``CollisionAvoidanceLimit`` (optional) keeping the distal part of each arm (forearm, wrist,
  hand: ``avoidance_arm_fraction`` of its bodies) away from the other arm's and from the torso/base.

Iteration stops when the position error < ``tol_pos_m`` and the rotation error < ``tol_rot_rad``
for every arm, or after ``max_iters``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from vista_core.embodiment import Embodiment


class IKParams(BaseModel):
    model_config = ConfigDict(allow_inf_nan=False)

    max_iters: int = Field(8, ge=1)
    tol_pos_m: float = Field(1e-4, gt=0)
    tol_rot_rad: float = Field(1e-3, gt=0)
    position_cost: float = 1.0
    orientation_cost: float = 0.3
    posture_cost: float = 1e-3
    damping: float = 1e-4
    collision_avoidance: bool = True
    avoidance_arm_fraction: float = Field(0.6, gt=0, le=1, description="distal share of each arm's bodies kept apart")
    collision_min_distance_m: float = Field(0.01, ge=0)
    collision_detection_m: float = Field(0.1, gt=0)
    solver: str = "daqp"


class TickVelocityLimit(mink.Limit):
    """Bounds the displacement accumulated since the tick started: ``|q + dq - q0| <= v_max T``."""

    def __init__(self, model, v_max: np.ndarray, period_s: float):
        self.nv = model.nv
        self.v_max = np.asarray(v_max, dtype=np.float64)
        self.period_s = period_s
        self.q0: np.ndarray | None = None
        self.limited = np.flatnonzero(np.isfinite(self.v_max))
        self.G = np.zeros((2 * len(self.limited), self.nv))
        self.G[np.arange(len(self.limited)), self.limited] = 1.0
        self.G[len(self.limited) + np.arange(len(self.limited)), self.limited] = -1.0
        self.dof_to_qpos = np.arange(self.nv)  # hinge/slide joints only: qpos index = dof index

    def start_tick(self, q: np.ndarray) -> None:
        self.q0 = q.copy()

    def compute_qp_inequalities(self, configuration, dt):  # noqa: D401 - mink interface
        moved = (configuration.q - self.q0)[self.dof_to_qpos[self.limited]]
        budget = self.v_max[self.limited] * self.period_s
        h = np.concatenate([budget - moved, budget + moved])
        return mink.Constraint(G=self.G, h=np.maximum(h, 0.0))


@dataclass
class IKResult:
    q: np.ndarray
    iterations: int
    converged: bool
    pos_err_m: dict[str, float]
    rot_err_rad: dict[str, float]


class TickIK:
    """IK state for one replay: call :meth:`solve` once per control tick."""

    def __init__(self, emb: Embodiment, arms: list[str], period_s: float, params: IKParams | None = None):
        m = emb.model
        if m.nq != m.nv:
            raise ValueError("replay supports hinge/slide joints only (no free or ball joints)")
        self.emb, self.arms, self.period_s = emb, arms, period_s
        self.p = params or IKParams()
        self.config = mink.Configuration(m, emb.home_qpos.copy())
        self.tasks = {a: mink.FrameTask(emb.spec.arms[a].ee_site, "site", position_cost=self.p.position_cost,
                                        orientation_cost=self.p.orientation_cost) for a in arms}
        self.posture = mink.PostureTask(m, cost=self.p.posture_cost)
        self.posture.set_target(emb.home_qpos)
        v = emb.velocity_limit.copy()
        driven = np.zeros(m.nv, bool)
        for a in arms:
            driven[emb.arms[a].dof_adr] = True
        v[~driven] = 0.0  # torso, fingers and idle arms hold their targets during IK
        self.velocity = TickVelocityLimit(m, v, period_s)
        self.limits: list = [mink.ConfigurationLimit(m), self.velocity]
        if self.p.collision_avoidance:
            pairs = self._avoidance_pairs()
            if pairs:
                self.limits.append(mink.CollisionAvoidanceLimit(
                    m, pairs, minimum_distance_from_collisions=self.p.collision_min_distance_m,
                    collision_detection_distance=self.p.collision_detection_m))

    def _avoidance_pairs(self):
        """Distal arm geoms against the other arm's distal geoms and against non-arm groups."""
        import mujoco

        m, emb = self.emb.model, self.emb
        pairs = []
        groups = emb.spec.collision.groups
        hands = {}
        for arm, spec in emb.spec.arms.items():
            body_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in groups.get(f"{arm}_arm", [])]
            tail = body_ids[-max(1, int(round(self.p.avoidance_arm_fraction * len(body_ids)))):]
            hands[arm] = [g for g in range(m.ngeom) if m.geom_bodyid[g] in tail and m.geom_group[g] == 3]
        if len(hands) == 2:
            pairs.append((hands["left"], hands["right"]))
        for arm, geoms in hands.items():
            other = [g for name, bodies in groups.items() if not name.startswith(arm) and name[:4] not in ("left", "righ")
                     for g in range(m.ngeom) if m.geom_group[g] == 3 and
                     mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) in bodies]
            if other and geoms:
                pairs.append((geoms, other))
        return pairs

    def solve(self, targets: dict[str, tuple[np.ndarray, np.ndarray]], q_start: np.ndarray) -> IKResult:
        """Joint targets reaching ``targets`` (arm -> (position m, quaternion wxyz)) from ``q_start``."""
        cfg = self.config
        cfg.update(q_start)
        self.velocity.start_tick(q_start)
        for a, (pos, quat) in targets.items():
            self.tasks[a].set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat), pos))
        tasks = [*self.tasks.values(), self.posture]
        it, converged = 0, False
        pos_err, rot_err = {}, {}
        for it in range(1, self.p.max_iters + 1):
            vel = mink.solve_ik(cfg, tasks, self.period_s, self.p.solver, damping=self.p.damping, limits=self.limits)
            cfg.integrate_inplace(vel, self.period_s)
            for a in targets:
                e = self.tasks[a].compute_error(cfg)
                pos_err[a], rot_err[a] = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
            if all(pos_err[a] < self.p.tol_pos_m and rot_err[a] < self.p.tol_rot_rad for a in targets):
                converged = True
                break
        return IKResult(cfg.q.copy(), it, converged, pos_err, rot_err)
