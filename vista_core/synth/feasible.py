"""Demonstrations that a robot can execute by construction: known answers for the scores.

:func:`joint_space_motion` samples a smooth motion in the robot's own joint space from home --
every arm joint a sum of two sinusoids with random phases, each joint about as fast relative to its
own limit (amplitude up to ``amplitude_rad``), time-scaled so the fastest joint peaks at
``speed_frac`` of its velocity limit, kept inside the joint ranges (with a margin) and
kept at least ``min_clearance_m`` from every self-collision pair along the whole path -- and writes
it as the TCP path of each arm by forward kinematics (robot frame; the alignment maps a path that
starts at the home TCP onto itself). Played as recorded it must score high on that robot; played
several times faster it must not.
"""

from __future__ import annotations

import numpy as np

from vista_core.embodiment import Embodiment
from vista_core.episode import ArmTrack, Episode, uniform_timestamps_ns
from vista_core.rotations import wxyz_to_xyzw


def joint_space_motion(emb: Embodiment, seed: int, *, seconds: float = 6.0, fps: float = 60.0, speed_frac: float = 0.4,
                       min_clearance_m: float = 0.03, amplitude_rad: float = 0.5, range_margin: float = 0.15,
                       attempts: int = 40) -> tuple[Episode, np.ndarray]:
    """(episode, joint path (N, nq)) of a feasible motion (see module doc); raises RuntimeError when
    no sample within ``attempts`` keeps its clearance."""
    import mujoco

    from vista_core.replay.collisions import CollisionMonitor

    m = emb.model
    rng = np.random.default_rng(seed)
    n = int(round(seconds * fps)) + 1
    t = np.arange(n) / fps
    ramp = np.clip(t / 1.0, 0, 1) * np.clip((t[-1] - t) / 1.0, 0, 1)
    ramp = ramp * ramp * (3 - 2 * ramp)  # smooth start and stop at home
    monitor = CollisionMonitor(emb, 0.1)
    d = mujoco.MjData(m)
    for _ in range(attempts):
        q = np.tile(emb.home_qpos, (n, 1))
        for a in emb.arms.values():
            jid = m.dof_jntid[a.dof_adr]
            lo, hi = m.jnt_range[jid, 0], m.jnt_range[jid, 1]
            for i, adr in enumerate(a.qpos_adr):
                f = rng.uniform(0.15, 0.35, 2)
                ph = rng.uniform(0, 2 * np.pi, 2)
                wave = np.sin(2 * np.pi * f[0] * t + ph[0]) - np.sin(ph[0]) + 0.5 * (np.sin(2 * np.pi * f[1] * t + ph[1]) - np.sin(ph[1]))
                # every joint about equally fast relative to its own limit (so a speed-up saturates many)
                peak = float(np.max(np.abs(np.gradient(ramp * wave, t))))
                scale = min(amplitude_rad / max(np.max(np.abs(wave)), 1e-9), emb.velocity_limit[a.dof_adr[i]] / max(peak, 1e-9))
                path = emb.home_qpos[adr] + ramp * wave * scale
                span = hi[i] - lo[i]
                q[:, adr] = np.clip(path, lo[i] + range_margin * span, hi[i] - range_margin * span)
        # scale time so the fastest joint peaks at speed_frac of its limit (keeps the path, changes speed)
        v = np.abs(np.gradient(q, 1.0 / fps, axis=0))
        util = max(float(np.max(v[:, a.qpos_adr] / emb.velocity_limit[a.dof_adr])) for a in emb.arms.values())
        stretch = util / speed_frac
        t_new = t * stretch
        ok = True
        poses = {name: np.zeros((n, 7)) for name in emb.arms}
        for k in range(n):
            d.qpos[:] = q[k]
            mujoco.mj_kinematics(m, d)
            if monitor(m, d)[0] < min_clearance_m:
                ok = False
                break
            for name, a in emb.arms.items():
                quat = np.empty(4)
                mujoco.mju_mat2Quat(quat, d.site_xmat[a.ee_site_id])
                poses[name][k] = np.concatenate([d.site_xpos[a.ee_site_id], wxyz_to_xyzw(quat)])
        if not ok:
            continue
        fps_new = fps / stretch
        t_ns = uniform_timestamps_ns(n, fps_new)
        arms = {name: ArmTrack(t_ns=t_ns, position=p[:, :3], quat_xyzw=p[:, 3:], gripper_width=np.full(n, 0.04))
                for name, p in poses.items()}
        ep = Episode(f"{emb.name}-joint-motion-{seed}", "synthetic", "synthetic", arms,
                     metadata={"speed_frac": speed_frac, "fps": fps_new, "min_clearance_m": min_clearance_m})
        return ep, q
    raise RuntimeError(f"no clear joint-space motion for {emb.name} in {attempts} attempts (seed {seed})")


def faster(ep: Episode, factor: float) -> Episode:
    """The same path played ``factor`` times faster (every time stamp divided by ``factor``)."""
    arms = {name: ArmTrack(t_ns=(a.t_ns / factor).astype(np.int64), position=a.position, quat_xyzw=a.quat_xyzw,
                           gripper_width=a.gripper_width,
                           gripper_t_ns=None if a.gripper_t_ns is None else (a.gripper_t_ns / factor).astype(np.int64))
            for name, a in ep.arms.items()}
    return Episode(f"{ep.episode_id}-x{factor:g}", ep.source, ep.format, arms, dict(ep.cameras), ep.task, dict(ep.metadata),
                   ep.expects)
