"""Score one episode on one embodiment: align, IK per tick, joint-level physics, measure.

Measured per control tick: the tracking error between the desired TCP pose and the pose reached
after the tick's physics (position m, rotation deg, per arm), the minimum distance over the
embodiment's self-collision pairs (m, and which pair), joint position/velocity utilisation. The
result keeps the raw maxima (:class:`~vista_core.scoring.aggregate.RawMeasures`) so any change of
weights, curves or collision thresholds is a :func:`~vista_core.scoring.aggregate.rescore`, and
names the likely cause at the worst-tracked tick.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import mujoco
import numpy as np

from vista_core.embodiment import Embodiment
from vista_core.episode import Episode
from vista_core.replay.alignment import Placement, align
from vista_core.replay.clearance import best_clearance
from vista_core.replay.collisions import CollisionMonitor
from vista_core.replay.ik import IKParams, TickIK
from vista_core.replay.sim import JointServoSim
from vista_core.scoring.aggregate import RawMeasures, ScoreParams, rescore
from vista_core.scoring.continuity import ContinuityMeasures, continuity_measures
from vista_core.settings import Settings, setting

SCORER_VERSION = "replay-2"  # settled start, all-pair avoidance + clearance, daqp QP, diagnosed causes


class ReplayParams(Settings):
    control_hz: float = setting(50.0, gt=0, title="control rate (Hz)", description="IK and controller ticks per second")
    home: str = setting("default", description="which home of the robot the demonstration is placed at ('paper': the authors')")
    settle: bool = setting(True, description="start from the first targets solved to convergence (not from the home joints)")
    physics_hz: float = setting(500.0, gt=0, title="physics rate (Hz)", description="MuJoCo steps per second")
    ik: IKParams = setting(default_factory=IKParams)
    collision_cutoff_m: float = setting(0.1, gt=0, title="collision distance cut-off (m)",
                                        description="distances beyond this are not resolved")
    keep_diagnostics: bool = setting(False, form=False)  # set by the run's diagnostics option, not a form field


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
    best_clearance_m: float | None = None  # s_sr < 50: the best posture's clearance at the closest tick (m)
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
    dot = abs(float(cur @ q_des))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))


def _joint_limits(emb: Embodiment, arm: str) -> tuple[np.ndarray, np.ndarray]:
    m = emb.model
    jid = m.dof_jntid[emb.arms[arm].dof_adr]
    return m.jnt_range[jid, 0], m.jnt_range[jid, 1]


def _at_limit(emb: Embodiment, arm: str, q: np.ndarray) -> list[str]:
    lo, hi = _joint_limits(emb, arm)
    qa = q[emb.arms[arm].qpos_adr]
    a = emb.arms[arm]
    return [a.joint_names[i] for i in range(len(qa)) if min(qa[i] - lo[i], hi[i] - qa[i]) < np.radians(1.0)]


def _smallest_singular(emb: Embodiment, arm: str, q: np.ndarray) -> float:
    m = emb.model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jac_p, jac_r = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jac_p, jac_r, emb.arms[arm].ee_site_id)
    sv = np.linalg.svd(np.vstack([jac_p, jac_r])[:, emb.arms[arm].dof_adr], compute_uv=False)
    return float(sv[min(5, len(sv) - 1)])


#: s_sr below which a replay's closest tick is checked for a better posture (best_clearance_m)
POSTURE_CHECK_BELOW = 50.0
#: a posture "was reachable" when the best one keeps the pair this much further apart (m)
POSTURE_SLACK_M = 0.005


def posture_note(pair: tuple[str, str] | None, replay_m: float, best_m: float, t_s: float) -> str:
    """The cause's posture sentence: whether the closest approach was forced by the TCP path."""
    where = f"{'–'.join(pair) if pair else 'closest pair'} at t={t_s:.2f}s"

    def gap(d: float) -> str:
        return f"{1000 * d:.0f} mm apart" if d >= 0 else f"overlapping by {-1000 * d:.0f} mm"

    if best_m <= replay_m + POSTURE_SLACK_M:
        return f"posture forced: {where}, the best posture keeps them {gap(best_m)}"
    return f"the replay's posture: {where} {gap(replay_m)}, {1000 * best_m:.0f} mm reachable"


#: how long the "without a time limit" check holds the worst tick's target (s of the replay's own
#: ticks), and the progress (m per second held) below which it stops early
HOLD_S = 2.0
HOLD_PROGRESS_M_PER_S = 0.001


def hold_target(ik: TickIK, arm: str, target: tuple[np.ndarray, np.ndarray], q: np.ndarray,
                hold_s: float = HOLD_S) -> tuple[float, float, np.ndarray]:
    """The closest the replay's own controller gets to ``target`` when it holds it from ``q``.

    The tick IK (the replay's solver, within its per-tick velocity budget, collision rows and
    joint limits) is iterated tick after tick on the one target, starting at the replay's
    configuration ``q`` of that tick, for up to ``hold_s`` seconds, stopping early once a second
    gains less than 1 mm. Returns the best (position error m, rotation error deg, q) over the
    start and every held tick, so it is never worse than where the replay stood. Unlike one
    unbounded quasi-static solve, each step stays within a tick's velocity budget, so the check
    cannot leap across the joint space and report a shortfall the replay never had.
    """
    site = ik.emb.arms[arm].ee_site_id
    data = ik.config.data
    qpos = np.asarray(q, float).copy()

    def error(qq: np.ndarray) -> tuple[float, float]:
        data.qpos[:] = qq
        mujoco.mj_kinematics(ik.config.model, data)
        return (float(np.linalg.norm(data.site_xpos[site] - target[0])), _rot_err_deg(target[1], data.site_xmat[site]))

    best = (*error(qpos), qpos.copy())
    ticks = max(1, int(round(hold_s / ik.period_s)))
    window = max(1, int(round(1.0 / ik.period_s)))
    mark = best[0]
    for i in range(1, ticks + 1):
        qpos = ik.solve({arm: target}, qpos).q.copy()
        pos, rot = error(qpos)
        if pos + 1e-3 * rot < best[0] + 1e-3 * best[1]:
            best = (pos, rot, qpos.copy())
        if pos < ik.p.tol_pos_m and np.radians(rot) < ik.p.tol_rot_rad:
            break
        if i % window == 0:
            if mark - best[0] < HOLD_PROGRESS_M_PER_S:
                break
            mark = best[0]
    return best


def diagnose(emb: Embodiment, arm: str, t_s: float, target: tuple[np.ndarray, np.ndarray], q: np.ndarray,
             q_cmds: np.ndarray, k: int, tick_s: float, ik: TickIK, min_dist: float,
             collision_margin: float, pos_err_m: float, rot_err_deg: float) -> str:
    """The true cause of the worst-tracked tick ``k`` (arm ``arm`` at ``t_s``).

    Every number comes from this replay: ``q`` is the configuration it commanded at tick ``k``,
    ``pos_err_m`` / ``rot_err_deg`` the error it measured there. The target is first held from
    ``q`` by the replay's own controller with no time limit (:func:`hold_target`): if even that
    leaves a residual (> 5 mm or > 2 deg) the target is **out of reach** of the arm from there --
    the shortfall reported is the best of that check and of the replay itself, so never larger than
    the replay's own error -- and what blocks it (a joint limit, the collision constraint, a
    singularity) is named. Otherwise the target was reachable and the replay lost it in time:
    **velocity-limited** (joints at their per-tick budget in the ticks before), **near
    singularity**, **collision avoidance**, **joint limit**, or else **tracking lag** of the joint
    controller.
    """
    where = f"{arm} arm at t={t_s:.2f}s"
    if pos_err_m <= 0.005 and rot_err_deg <= 1.0:
        return f"tracked within 5 mm / 1 deg (worst: {1000 * pos_err_m:.1f} mm, {rot_err_deg:.2f} deg, {where})"
    short_m, short_deg, q_best = hold_target(ik, arm, target, q)
    if short_m > 0.005 or short_deg > 2.0:
        if short_m > pos_err_m:  # the replay's own pose stays the closest known
            short_m, short_deg = pos_err_m, rot_err_deg
        blocks = _at_limit(emb, arm, q_best)
        detail = [f"joint limit {', '.join(blocks)}"] if blocks else []
        if ik.collision_active():
            detail.append("collision constraint")
        if _smallest_singular(emb, arm, q_best) < 0.02:
            detail.append("singular")
        return (f"out of reach: {where}, {1000 * short_m:.0f} mm / {short_deg:.0f} deg short "
                f"even without a time limit" + (f" ({'; '.join(detail)})" if detail else ""))
    a = emb.arms[arm]
    lo = max(0, k - 5)
    dq = np.abs(np.diff(q_cmds[lo:k + 2], axis=0))[:, a.qpos_adr] / tick_s  # commanded joint speeds
    vmax = emb.velocity_limit[a.dof_adr]
    fast = [a.joint_names[i] for i in range(len(vmax)) if dq.shape[0] and dq[:, i].max() >= 0.98 * vmax[i]]
    if fast:
        return f"velocity-limited: {', '.join(fast)} ({where})"
    if _smallest_singular(emb, arm, q) < 0.02:
        return f"near singularity ({where})"
    if min_dist < collision_margin + 0.002:
        return f"collision avoidance active ({where})"
    limits = _at_limit(emb, arm, q)
    if limits:
        return f"joint at position limit: {', '.join(limits)} ({where})"
    return f"tracking lag (controller bandwidth) ({where})"


def score_episode(ep: Episode, emb: Embodiment, params: ReplayParams | None = None,
                  score_params: ScoreParams | None = None, *, placement: Placement | None = None,
                  time_scale: float = 1.0, continuity: ContinuityMeasures | None = None) -> EpisodeScore:
    """Replay ``ep`` on ``emb`` once and score it (the episode must have passed the pre-check).

    ``placement`` places the demonstration rigidly (default: at home, the paper's rule);
    ``time_scale`` k plays it k times slower (retiming). The replay starts from a settled
    configuration: the first targets solved quasi-statically to convergence from home before the
    clock starts, so the first ticks measure the demonstration, not an approach to it.
    ``continuity``: s_tc's raw measures when the caller has them already (they do not depend on the
    robot).
    """
    p = params or ReplayParams()
    t0 = time.perf_counter()
    emb = emb.with_home(p.home)
    cont = continuity or continuity_measures(ep)
    traj = align(ep, emb, p.control_hz, placement=placement, time_scale=time_scale)
    arms = list(traj.arms)
    tick_s = 1.0 / p.control_hz
    ik = TickIK(emb, arms, tick_s, p.ik)
    static_ik = TickIK(emb, arms, tick_s, p.ik, velocity_limited=False)
    sim = JointServoSim(emb, p.control_hz, p.physics_hz)
    monitor = CollisionMonitor(emb, p.collision_cutoff_m)
    T = len(traj.t_s)
    pos_err = np.zeros((T, len(arms)))
    rot_err = np.zeros((T, len(arms)))
    min_dist = np.zeros(T)
    pair_idx = np.full(T, -1)
    q_hist = np.zeros((T, emb.model.nq))  # reached joint positions per tick (the best-clearance check starts there)
    reached = {a: np.zeros((T, 7)) for a in arms} if p.keep_diagnostics else None
    ik_ok = np.zeros(T, bool)
    q_cmds = np.zeros((T + 1, emb.model.nq))  # commanded joint targets; row 0 = the settled start
    q_cmds[0] = emb.home_qpos
    t_ik = t_phys = t_col = 0.0
    s = time.perf_counter()
    if p.settle:
        first = {a: (traj.arms[a].position[0], traj.arms[a].quat_wxyz[0]) for a in arms}
        q_cmds[0] = static_ik.solve(first, emb.home_qpos, max_iters=200).q
        for a in arms:
            g = traj.arms[a].gripper_m
            if g is not None and emb.arms[a].gripper is not None:
                q_cmds[0][emb.arms[a].gripper_qpos_adr] = emb.gripper_qpos(a, g[0])
        sim.reset(q_cmds[0])
    t_settle = time.perf_counter() - s
    # per-tick inputs prepared once: targets and finger positions (the gripper law is affine)
    tgt_pos = [traj.arms[a].position for a in arms]
    tgt_quat = [traj.arms[a].quat_wxyz for a in arms]
    fingers = []
    for a in arms:
        g, gr = traj.arms[a].gripper_m, emb.arms[a].gripper
        if g is not None and gr is not None:
            fingers.append((emb.arms[a].gripper_qpos_adr, gr.scale * np.clip(np.asarray(g, float), 0.0, gr.max_width_m) + gr.offset))
    sites = [emb.arms[a].ee_site_id for a in arms]
    if ik.native is not None:  # the same loop in C (vista_core/replay/native)
        from vista_core.replay import native

        f_adr = [np.atleast_1d(adr) for adr, _ in fingers]
        f_val = [np.broadcast_to(np.asarray(w, float).reshape(T, -1), (T, len(a))) for a, (_, w) in zip(f_adr, fingers)]
        out = native.run_ticks(ik.native, sim, monitor.dist, np.concatenate([np.stack(tgt_pos, 1), np.stack(tgt_quat, 1)], axis=2),
                               np.concatenate(f_adr).astype(int) if f_adr else np.zeros(0, int),
                               np.concatenate(f_val, axis=1) if f_val else np.zeros((T, 0)), p.ik.max_iters, q_cmds,
                               True)
        site_pos, site_mat = out["site_pos"], out["site_mat"]
        min_dist, pair_idx, ik_ok = out["min_dist"], out["pair_idx"].astype(int), out["ik_ok"]
        q_hist[:] = out["qpos"]
        t_ik, t_phys, t_col = out["timing"]["ik"], out["timing"]["physics"], out["timing"]["collision"]
    else:
        site_pos = np.zeros((T, len(arms), 3))
        site_mat = np.zeros((T, len(arms), 9))
        for k in range(T):
            targets = {a: (tgt_pos[i][k], tgt_quat[i][k]) for i, a in enumerate(arms)}
            s = time.perf_counter()
            res = ik.solve(targets, q_cmds[k])
            t_ik += time.perf_counter() - s
            q_new = res.q
            for adr, width in fingers:
                q_new[adr] = width[k]
            s = time.perf_counter()
            sim.step_tick(q_new)
            t_phys += time.perf_counter() - s
            d = sim.data
            site_pos[k] = d.site_xpos[sites]
            site_mat[k] = d.site_xmat[sites]
            s = time.perf_counter()
            min_dist[k], pair_idx[k] = monitor(sim.model, d)
            t_col += time.perf_counter() - s
            ik_ok[k] = res.converged
            q_hist[k] = d.qpos
            q_cmds[k + 1] = q_new
    for i, a in enumerate(arms):
        delta = site_pos[:, i] - tgt_pos[i]
        pos_err[:, i] = np.sqrt(np.einsum("ij,ij->i", delta, delta))
        rot_err[:, i] = [_rot_err_deg(tgt_quat[i][k], site_mat[k, i]) for k in range(T)]
        if reached is not None:
            q4 = np.empty(4)
            for k in range(T):
                mujoco.mju_mat2Quat(q4, site_mat[k, i])
                reached[a][k] = np.concatenate([site_pos[k, i], q4])
    # the worst-tracked tick: lowest per-tick fidelity score (position and rotation on their curves)
    sp = score_params or ScoreParams()
    per_tick = np.minimum(sp.pos_curve(1000 * pos_err), sp.rot_curve(rot_err))  # (T, arms)
    # ties (every tick on the curves' plateau, say) go to the largest error, not to tick 0
    lowest = per_tick.min(axis=1)
    ties = np.flatnonzero(lowest <= lowest.min())
    kw = int(ties[np.argmax(pos_err[ties].max(axis=1) + 1e-3 * rot_err[ties].max(axis=1))])
    worst_arm = np.flatnonzero(per_tick[kw] <= per_tick[kw].min())
    iw = int(worst_arm[np.argmax(pos_err[kw, worst_arm])])
    arm_w = arms[iw]
    s = time.perf_counter()
    cause = diagnose(emb, arm_w, float(traj.t_s[kw]), (traj.arms[arm_w].position[kw], traj.arms[arm_w].quat_wxyz[kw]),
                     q_cmds[kw + 1], q_cmds, kw, tick_s, ik, float(min_dist[kw]), p.ik.collision_min_distance_m,
                     float(pos_err[kw, iw]), float(rot_err[kw, iw]))
    t_diag = time.perf_counter() - s
    kc = int(np.argmin(min_dist))
    raw = RawMeasures(cont.max_step_pos_m, cont.max_step_rot_deg, float(min_dist.min()),
                      float(pos_err.max()), float(rot_err.max()))
    sc = rescore(raw, score_params)
    pair = emb.pair_names(tuple(emb.collision_pairs[pair_idx[kc]])) if pair_idx[kc] >= 0 else None
    best_clear = None
    if sc.s_sr < POSTURE_CHECK_BELOW:  # could another posture have kept the closest pair further apart?
        s = time.perf_counter()
        best_clear = best_clearance(emb, arms, q_hist[max(kc - 1, 0)], q_hist[kc], tick_s, p.ik).best_m
        t_diag += time.perf_counter() - s
        cause += "; " + posture_note(pair, raw.min_collision_dist_m, best_clear, float(traj.t_s[kc]))
    diag = None
    if p.keep_diagnostics:
        names = {i: "|".join(emb.pair_names(tuple(emb.collision_pairs[i]))) for i in set(pair_idx.tolist()) if i >= 0}
        diag = {"t_s": traj.t_s, "min_pair_distance_m": min_dist, "min_pair": np.array([names.get(int(i), "") for i in pair_idx]),
                "ik_converged": ik_ok, "qpos": q_hist, "q_cmd": q_cmds[1:]}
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
        max_track_arm=arm_w, max_track_t_s=float(traj.t_s[kw]), cause=cause, best_clearance_m=best_clear,
        timing_s={"total": total, "ik": t_ik, "physics": t_phys, "collision": t_col, "settle": t_settle,
                  "diagnose": t_diag, "bookkeeping": total - t_ik - t_phys - t_col - t_settle - t_diag},
        diagnostics=diag,
    )
