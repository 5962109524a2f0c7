"""Placement search cost against one replay, and retiming cost, per embodiment.

Episode: both arms move outward (+x) 12 cm further than the home has room for, at 10 cm/s, so the
home placement cannot execute it and the search has work to do. Printed per robot: one replay
(home placement; the baseline, same process, same episode), the search alone (screening +
pattern search, no final replay), the whole ``placement="search"`` verdict (home replay + search
+ the replay at the placement found), S_home and S_placed; then the retiming verdict of a
joint-space motion played 3x too fast (bisection over replays).

Goal (issue): the search <= 3x one replay.

Usage: python benchmarks/placement_search.py [--robots rm75,acone,r1pro] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import robots
from vista_core.episode import ArmTrack, Episode, uniform_timestamps_ns
from vista_core.replay.engine import score_episode
from vista_core.replay.placement import PlacementParams, RetimeParams, screener_for, search_placement
from vista_core.replay.room import sweep
from vista_core.replay.verdict import VerdictParams, verdict
from vista_core.synth.feasible import faster, joint_space_motion


def outward(dist_m: float, speed: float = 0.1, fps: float = 60.0) -> Episode:
    n = int(dist_m / speed * 1.5 * fps) + 1
    s = np.linspace(0, 1, n)
    s = s * s * (3 - 2 * s)
    arms = {a: ArmTrack(t_ns=uniform_timestamps_ns(n, fps), position=np.array([0.4, y, 0.3]) + np.outer(s * dist_m, [1.0, 0, 0]),
                        quat_xyzw=np.tile([0, 0, 0, 1.0], (n, 1)), gripper_width=np.full(n, 0.05))
            for a, y in (("left", 0.2), ("right", -0.2))}
    return Episode("outward", "bench", "synthetic", arms)


def best_of(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", default="rm75,acone,r1pro")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"{'robot':<7} {'ticks':>6} {'replay s':>9} {'search s':>9} {'ratio':>6} {'verdict s':>10} {'S_home':>7} {'S_placed':>9}  placement")
    for name in args.robots.split(","):
        emb = robots.load(name)
        room, _ = sweep(emb, "left", "+x", step_m=0.01, max_m=1.2)
        ep = outward(room + 0.12)
        t_rep, home = best_of(lambda: score_episode(ep, emb), args.repeats)
        t_search, found = best_of(lambda: search_placement(screener_for(ep, emb, 50.0, PlacementParams().waypoints), PlacementParams()),
                                  args.repeats)
        t_v, v = best_of(lambda: verdict(ep, emb, params=VerdictParams(placement="search")), 1)
        off = v.placement.offset_m
        print(f"{name:<7} {home.n_ticks:>6} {t_rep:>9.2f} {t_search:>9.2f} {t_search / t_rep:>6.2f} {t_v:>10.2f} {v.S_home:>7.1f} "
              f"{v.S_placed:>9.1f}  ({off[0]:+.2f}, {off[1]:+.2f}, {off[2]:+.2f}) m {v.placement.yaw_deg:+.0f} deg, "
              f"{found.n_screens} screens")
    print("\nretiming a joint-space motion played 3x too fast (bisection over replays, tol 0.02 in k):")
    for name in args.robots.split(","):
        emb = robots.load(name)
        ep, _ = joint_space_motion(emb, 3, amplitude_rad=0.7)
        orig = score_episode(ep, emb)
        t_one, fast1 = best_of(lambda: score_episode(faster(ep, 3.0), emb), 1)
        t_rt, v = best_of(lambda: verdict(faster(ep, 3.0), emb, params=VerdictParams(retime=RetimeParams())), 1)
        k = f"{v.retime_factor:.3f}" if v.retime_factor else "none"
        sr = f"{v.S_retimed:.1f}" if v.S_retimed is not None else "-"
        print(f"  {name:<7} original S {orig.S:5.1f}; 3x: S {fast1.S:5.1f} (one replay {t_one:.2f} s); retime factor {k}, "
              f"S_retimed {sr} ({t_rt:.1f} s, {t_rt / max(t_one, 1e-9):.1f} replays)")
    print("\ngoal: search <= 3x one replay")


if __name__ == "__main__":
    main()
