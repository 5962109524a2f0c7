"""Room to move: how far each arm's TCP can travel from home along ±x, ±y, ±z at home orientation.

The sweep is quasi-static: the target moves from the home TCP along one robot-frame axis in
``step_m`` steps, the orientation held at home's, and the replay's own IK (joint limits, collision
avoidance, the clearance term; no velocity limit, since nothing is timed) is solved to convergence
from the previous solution at each step. The room along that direction is the last distance whose
solution stays within ``tol_m`` of the target with no self-collision pair closer than
``min_clearance_m`` and the arm's Jacobian not singular (smallest singular value of the 6 x n
arm Jacobian >= ``min_singular``). The other arm holds its home. Each direction also reports what
stopped it: ``reach`` (IK residual), ``joint limit``, ``collision`` or ``singularity``, or
``max`` when the sweep reached ``max_m``.

Directions: ``+x`` forward, ``+y`` to the robot's left, ``+z`` up (robot frame). For the left arm
``+y`` is outward, for the right arm inward.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vista_core.embodiment import Embodiment

DIRECTIONS = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


@dataclass
class Room:
    """Per direction: room (m) and what limited it."""

    arm: str
    room_m: dict[str, float] = field(default_factory=dict)
    limit: dict[str, str] = field(default_factory=dict)

    @property
    def least(self) -> float:
        return min(self.room_m.values()) if self.room_m else 0.0


def sweep(emb: Embodiment, arm: str, direction: str, *, step_m: float = 0.001, max_m: float = 0.30, tol_m: float = 0.005,
          min_clearance_m: float = 0.005, min_singular: float = 0.005, q_home: np.ndarray | None = None) -> tuple[float, str]:
    """Room (m) along ``direction`` for ``arm`` and the limiting reason (see module doc)."""
    import mujoco

    from vista_core.replay.collisions import CollisionMonitor
    from vista_core.replay.ik import IKParams, TickIK

    q0 = emb.home_qpos.copy() if q_home is None else np.asarray(q_home, float).copy()
    d = emb.make_data(q0)
    a = emb.arms[arm]
    p_home, q_home_wxyz = emb.site_pose(d, a.ee_site_id)
    ik = TickIK(emb, [arm], 1.0, IKParams(max_iters=40), velocity_limited=False, home_qpos=q0)
    u = np.asarray(DIRECTIONS[direction], float)
    q = q0.copy()
    jid = [emb.model.dof_jntid[i] for i in a.dof_adr]
    lo, hi = emb.model.jnt_range[jid, 0], emb.model.jnt_range[jid, 1]
    jac_p, jac_r = np.zeros((3, emb.model.nv)), np.zeros((3, emb.model.nv))
    monitor = CollisionMonitor(emb, 0.05)
    n = int(round(max_m / step_m))
    for k in range(1, n + 1):
        target = p_home + u * (k * step_m)
        res = ik.solve({arm: (target, q_home_wxyz)}, q)
        d.qpos[:] = res.q
        mujoco.mj_kinematics(emb.model, d)
        err = float(np.linalg.norm(d.site_xpos[a.ee_site_id] - target))
        qa = res.q[a.qpos_adr]
        if err > tol_m:
            at_limit = np.any(np.minimum(qa - lo, hi - qa) < 1e-3)
            return (k - 1) * step_m, "joint limit" if at_limit else ("collision" if ik.collision_active() else "reach")
        dist, _ = monitor(emb.model, d)
        if dist < min_clearance_m:
            return (k - 1) * step_m, "collision"
        mujoco.mj_comPos(emb.model, d)
        mujoco.mj_jacSite(emb.model, d, jac_p, jac_r, a.ee_site_id)
        sv = np.linalg.svd(np.vstack([jac_p, jac_r])[:, a.dof_adr], compute_uv=False)
        if sv[min(5, len(sv) - 1)] < min_singular:
            return (k - 1) * step_m, "singularity"
        q = res.q
    return n * step_m, "max"


def room(emb: Embodiment, arm: str, **kw) -> Room:
    """The sweep along all six directions for one arm."""
    out = Room(arm)
    for name in DIRECTIONS:
        out.room_m[name], out.limit[name] = sweep(emb, arm, name, **kw)
    return out
