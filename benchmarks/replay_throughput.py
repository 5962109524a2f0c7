"""Replay throughput: control ticks per second per core, per embodiment, with a time breakdown,
against a deliberately naive baseline run on the same trajectory in the same process.

Trajectory: 60 s, dual arm, smooth Lissajous motions of +-8 cm / +-20 deg around the start pose,
sampled at 60 Hz (replayed at 50 Hz control, 500 Hz physics).

Baseline ("naive"): one mink IK step per tick (no convergence loop, no velocity budget, no
collision avoidance), every physics substep followed by a full ``mj_forward``, and a distance query
for every self-collision pair every tick (no bounding-sphere prefilter).

Usage: python benchmarks/replay_throughput.py [--seconds 60] [--robots rm75,acone,r1pro]
Target (issue): >= 2,000 ticks/s per core on rm75 with everything on.
"""

from __future__ import annotations

import argparse
import time

import mink
import mujoco
import numpy as np

import robots
from vista_core.episode import ArmTrack, Episode, uniform_timestamps_ns
from vista_core.replay.alignment import align
from vista_core.replay.engine import score_episode
from vista_core.rotations import quat_multiply, rotvec_to_quat


def trajectory(seconds: float, fps: float = 60.0) -> Episode:
    n = int(seconds * fps) + 1
    t = np.arange(n) / fps
    arms = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        off = np.stack([0.08 * np.sin(2 * np.pi * t / 7.0), sign * 0.08 * np.sin(2 * np.pi * t / 5.0),
                        0.06 * np.sin(2 * np.pi * t / 11.0)], 1)
        rv = np.stack([np.radians(10) * np.sin(2 * np.pi * t / 9.0), np.zeros(n), np.radians(20) * np.sin(2 * np.pi * t / 6.0)], 1)
        quat = quat_multiply(rotvec_to_quat(rv), np.tile([1.0, 0, 0, 0], (n, 1)))
        arms[side] = ArmTrack(t_ns=uniform_timestamps_ns(n, fps), position=np.array([0.45, sign * 0.2, 0.25]) + off,
                              quat_xyzw=quat, gripper_width=0.05 + 0.03 * np.sin(t))
    return Episode("bench-60s", "bench", "synthetic", arms)


def naive(ep: Episode, emb, control_hz: float = 50.0, physics_hz: float = 500.0) -> dict[str, float]:
    m = emb.model
    traj = align(ep, emb, control_hz)
    cfg = mink.Configuration(m, emb.home_qpos.copy())
    tasks = {a: mink.FrameTask(emb.spec.arms[a].ee_site, "site", position_cost=1.0, orientation_cost=0.3) for a in traj.arms}
    limits = [mink.ConfigurationLimit(m)]
    d = mujoco.MjData(m)
    d.qpos[:] = emb.home_qpos
    sub = int(round(physics_hz / control_hz))
    m.opt.timestep = 1.0 / physics_hz
    act_q = np.array([m.jnt_qposadr[m.actuator_trnid[i, 0]] for i in range(m.nu)])
    fromto = np.zeros(6)
    t_ik = t_phys = t_col = 0.0
    start = time.perf_counter()
    for k in range(len(traj.t_s)):
        s = time.perf_counter()
        for a, tk in tasks.items():
            tk.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(traj.arms[a].quat_wxyz[k]), traj.arms[a].position[k]))
        v = mink.solve_ik(cfg, list(tasks.values()), 1.0 / control_hz, "daqp", damping=1e-4, limits=limits)
        cfg.integrate_inplace(v, 1.0 / control_hz)
        t_ik += time.perf_counter() - s
        s = time.perf_counter()
        d.ctrl[:] = cfg.q[act_q]
        for _ in range(sub):
            mujoco.mj_step(m, d)
            mujoco.mj_forward(m, d)
        t_phys += time.perf_counter() - s
        s = time.perf_counter()
        best = 1.0
        for ga, gb in emb.collision_pairs:
            best = min(best, mujoco.mj_geomDistance(m, d, ga, gb, 0.1, fromto))
        t_col += time.perf_counter() - s
    total = time.perf_counter() - start
    return {"ticks": len(traj.t_s), "total": total, "ik": t_ik, "physics": t_phys, "collision": t_col,
            "bookkeeping": total - t_ik - t_phys - t_col}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--robots", default="rm75,acone,r1pro")
    args = ap.parse_args()
    ep = trajectory(args.seconds)
    print(f"trajectory: {args.seconds:.0f} s dual-arm, 60 Hz samples -> 50 Hz control, 500 Hz physics; 1 core\n")
    print(f"{'robot':<7} {'variant':<9} {'ticks/s':>8} {'IK %':>6} {'phys %':>7} {'coll %':>7} {'book %':>7}  scores")
    for name in args.robots.split(","):
        ours = score_episode(ep, robots.load(name))
        tm = ours.timing_s
        rate = ours.n_ticks / tm["total"]
        print(f"{name:<7} {'vista':<9} {rate:>8.0f} {100 * tm['ik'] / tm['total']:>6.1f} {100 * tm['physics'] / tm['total']:>7.1f} "
              f"{100 * tm['collision'] / tm['total']:>7.1f} {100 * tm['bookkeeping'] / tm['total']:>7.1f}  "
              f"s_sr {ours.s_sr:.1f} s_ef {ours.s_ef:.1f}")
        nv = naive(ep, robots.load(name))
        nrate = nv["ticks"] / nv["total"]
        print(f"{name:<7} {'naive':<9} {nrate:>8.0f} {100 * nv['ik'] / nv['total']:>6.1f} {100 * nv['physics'] / nv['total']:>7.1f} "
              f"{100 * nv['collision'] / nv['total']:>7.1f} {100 * nv['bookkeeping'] / nv['total']:>7.1f}  "
              f"(ratio vista/naive {rate / nrate:.2f}x)")
    print("\ntarget: >= 2000 ticks/s per core on rm75 with IK-to-convergence, limits, avoidance, physics and collision checks")


if __name__ == "__main__":
    main()
