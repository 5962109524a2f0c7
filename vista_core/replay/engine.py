"""Score one episode on one embodiment: align, IK per tick, joint-level physics, measure.

Measured per control tick: the tracking error between the desired TCP pose and the pose reached
after the tick's physics (position m, rotation deg, per arm), the minimum distance over the
embodiment's self-collision pairs (m, and which pair), joint position/velocity utilisation. The
result keeps the raw maxima (:class:`~vista_core.scoring.aggregate.RawMeasures`) so any change of
weights, curves or collision thresholds is a :func:`~vista_core.scoring.aggregate.rescore`, and
names the likely cause at the worst-tracked tick.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from vista_core.embodiment import Embodiment
from vista_core.episode import Episode
from vista_core.replay.alignment import align
from vista_core.replay.ik import IKParams, TickIK
from vista_core.replay.sim import JointServoSim
from vista_core.scoring.aggregate import RawMeasures, ScoreParams, rescore
from vista_core.scoring.continuity import continuity_measures

SCORER_VERSION = "replay-1"


class ReplayParams(BaseModel):
    model_config = ConfigDict(allow_inf_nan=False)

    control_hz: float = Field(50.0, gt=0)
    physics_hz: float = Field(500.0, gt=0)
    ik: IKParams = Field(default_factory=IKParams)
    collision_cutoff_m: float = Field(0.1, gt=0, description="distances beyond this are not resolved")
    keep_diagnostics: bool = False


@dataclass
class EpisodeScore:
    episode_id: str
    embodiment: str
    s_tc: float
    s_sr: float
    s_ef: float
    S: float
    raw: RawMeasures
    control_hz: float
    n_ticks: int
    sample_hz: float
    min_collision_pair: list[str] | None
    min_collision_t_s: float
    max_track_arm: str | None
    max_track_t_s: float
    cause: str
    timing_s: dict[str, float] = field(default_factory=dict)
    diagnostics: dict[str, np.ndarray] | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("diagnostics")
        raw = d.pop("raw")
        d.update(raw)
        return d


def _rot_err_deg(q_des: np.ndarray, xmat: np.ndarray) -> float:
    cur = np.empty(4)
    mujoco.mju_mat2Quat(cur, xmat)
    dot = abs(float(np.dot(cur, q_des)))
    return float(np.degrees(2.0 * np.arccos(min(1.0, dot))))


class _CollisionMonitor:
    """Minimum distance over the self-collision pairs, with a bounding-sphere prefilter."""

    def __init__(self, emb: Embodiment, cutoff: float):
        self.m, self.pairs, self.cutoff = emb.model, np.asarray(emb.collision_pairs, dtype=int).reshape(-1, 2), cutoff
        self.rbound = emb.model.geom_rbound
        self.fromto = np.zeros(6)

    def __call__(self, model, data) -> tuple[float, int]:
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        centre = np.linalg.norm(data.geom_xpos[a] - data.geom_xpos[b], axis=1) - self.rbound[a] - self.rbound[b]
        best, where = self.cutoff, -1
        for k in np.flatnonzero(centre < self.cutoff):
            dist = mujoco.mj_geomDistance(model, data, int(a[k]), int(b[k]), self.cutoff, self.fromto)
            if dist < best:
                best, where = dist, int(k)
        return best, where


def _cause(emb: Embodiment, arm: str, q: np.ndarray, q_prev: np.ndarray, tick_s: float, ik_ok: bool,
           collision_margin: float, min_dist: float, data) -> str:
    m = emb.model
    a = emb.arms[arm]
    jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in a.joint_names]
    lo, hi = m.jnt_range[jid, 0], m.jnt_range[jid, 1]
    qa = q[a.qpos_adr]
    at_limit = [a.joint_names[i] for i in range(len(jid)) if min(qa[i] - lo[i], hi[i] - qa[i]) < np.radians(1.0)]
    if at_limit:
        return f"joint at position limit: {', '.join(at_limit)}"
    v = np.abs(q - q_prev)[a.qpos_adr] / tick_s
    vmax = emb.velocity_limit[a.dof_adr]
    fast = [a.joint_names[i] for i in range(len(jid)) if v[i] >= 0.98 * vmax[i]]
    if fast:
        return f"velocity-limited: {', '.join(fast)}"
    if min_dist < collision_margin + 0.002:
        return "collision avoidance active"
    jac_p, jac_r = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, data, jac_p, jac_r, a.ee_site_id)
    sv = np.linalg.svd(np.vstack([jac_p, jac_r])[:, a.dof_adr], compute_uv=False)
    if sv[-1] < 0.02:
        return f"near singularity (smallest singular value {sv[-1]:.3f})"
    if not ik_ok:
        return "target out of reach (IK did not converge)"
    return "tracking lag (controller bandwidth)"


def score_episode(ep: Episode, emb: Embodiment, params: ReplayParams | None = None,
                  score_params: ScoreParams | None = None) -> EpisodeScore:
    """Replay ``ep`` on ``emb`` once and score it (the episode must have passed the pre-check)."""
    p = params or ReplayParams()
    t0 = time.perf_counter()
    cont = continuity_measures(ep)
    traj = align(ep, emb, p.control_hz)
    arms = list(traj.arms)
    tick_s = 1.0 / p.control_hz
    ik = TickIK(emb, arms, tick_s, p.ik)
    sim = JointServoSim(emb, p.control_hz, p.physics_hz)
    monitor = _CollisionMonitor(emb, p.collision_cutoff_m)
    T = len(traj.t_s)
    pos_err = np.zeros((T, len(arms)))
    rot_err = np.zeros((T, len(arms)))
    min_dist = np.zeros(T)
    pair_idx = np.full(T, -1)
    q_hist = np.zeros((T, emb.model.nq)) if p.keep_diagnostics else None
    reached = {a: np.zeros((T, 7)) for a in arms} if p.keep_diagnostics else None
    ik_ok = np.zeros(T, bool)
    q_cmds = np.zeros((T + 1, emb.model.nq))  # commanded joint targets; row 0 = home
    q_cmds[0] = emb.home_qpos
    t_ik = t_phys = t_col = 0.0
    for k in range(T):
        targets = {a: (traj.arms[a].position[k], traj.arms[a].quat_wxyz[k]) for a in arms}
        s = time.perf_counter()
        res = ik.solve(targets, q_cmds[k])
        t_ik += time.perf_counter() - s
        q_new = res.q
        for a in arms:
            g = traj.arms[a].gripper_m
            if g is not None and emb.arms[a].gripper is not None:
                q_new[emb.arms[a].gripper_qpos_adr] = emb.gripper_qpos(a, g[k])
        s = time.perf_counter()
        sim.step_tick(q_new)
        t_phys += time.perf_counter() - s
        d = sim.data
        for i, a in enumerate(arms):
            site = emb.arms[a].ee_site_id
            pos_err[k, i] = float(np.linalg.norm(d.site_xpos[site] - targets[a][0]))
            rot_err[k, i] = _rot_err_deg(targets[a][1], d.site_xmat[site])
            if reached is not None:
                q = np.empty(4)
                mujoco.mju_mat2Quat(q, d.site_xmat[site])
                reached[a][k] = np.concatenate([d.site_xpos[site], q])
        s = time.perf_counter()
        min_dist[k], pair_idx[k] = monitor(sim.model, d)
        t_col += time.perf_counter() - s
        ik_ok[k] = res.converged
        if q_hist is not None:
            q_hist[k] = d.qpos
        q_cmds[k + 1] = q_new
    # the worst-tracked tick: lowest per-tick fidelity score (position and rotation on their curves)
    sp = score_params or ScoreParams()
    per_tick = np.minimum(sp.pos_curve(1000 * pos_err), sp.rot_curve(rot_err))  # (T, arms)
    kw = int(np.argmin(per_tick.min(axis=1)))
    arm_w = arms[int(np.argmin(per_tick[kw]))]
    tw, qw, qpw = traj.t_s[kw], q_cmds[kw + 1], q_cmds[kw]
    # the cause is judged on the state at the worst tick (re-created for the Jacobian)
    dw = mujoco.MjData(emb.model)
    dw.qpos[:] = qw
    mujoco.mj_kinematics(emb.model, dw)
    mujoco.mj_comPos(emb.model, dw)
    cause = _cause(emb, arm_w, qw, qpw, tick_s, bool(ik_ok[kw]), p.ik.collision_min_distance_m, float(min_dist[kw]), dw)
    kc = int(np.argmin(min_dist))
    raw = RawMeasures(cont.max_step_pos_m, cont.max_step_rot_deg, float(min_dist.min()),
                      float(pos_err.max()), float(rot_err.max()))
    sc = rescore(raw, score_params)
    pair = emb.pair_names(tuple(emb.collision_pairs[pair_idx[kc]])) if pair_idx[kc] >= 0 else None
    diag = None
    if p.keep_diagnostics:
        names = {i: "|".join(emb.pair_names(tuple(emb.collision_pairs[i]))) for i in set(pair_idx.tolist()) if i >= 0}
        diag = {"t_s": traj.t_s, "min_pair_distance_m": min_dist, "min_pair": np.array([names.get(int(i), "") for i in pair_idx]),
                "ik_converged": ik_ok, "qpos": q_hist}
        for i, a in enumerate(arms):
            diag[f"{a}_desired"] = np.concatenate([traj.arms[a].position, traj.arms[a].quat_wxyz], axis=1)
            diag[f"{a}_reached"] = reached[a]
            diag[f"{a}_pos_err_m"] = pos_err[:, i]
            diag[f"{a}_rot_err_deg"] = rot_err[:, i]
    total = time.perf_counter() - t0
    return EpisodeScore(
        episode_id=ep.episode_id, embodiment=emb.name, s_tc=sc.s_tc, s_sr=sc.s_sr, s_ef=sc.s_ef, S=sc.S, raw=raw,
        control_hz=p.control_hz, n_ticks=T, sample_hz=cont.sample_hz,
        min_collision_pair=list(pair) if pair else None, min_collision_t_s=float(traj.t_s[kc]),
        max_track_arm=arm_w, max_track_t_s=float(tw), cause=cause,
        timing_s={"total": total, "ik": t_ik, "physics": t_phys, "collision": t_col,
                  "bookkeeping": total - t_ik - t_phys - t_col},
        diagnostics=diag,
    )
