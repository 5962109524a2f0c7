"""Placement search cost against one replay, and retiming cost, per embodiment.

Episode: both arms move outward (+x) 12 cm further than the home has room for, at 10 cm/s, so the
home placement cannot execute it and the search has work to do. Printed per robot: one replay
(home placement; the baseline, same process, same episode), the search alone (screening +
pattern search, no final replay), the whole ``placement="search"`` verdict (home replay + search
+ the replay at the placement found), S_home and S_placed; then the retiming verdict of a
joint-space motion played 3x too fast (bisection over replays).

Then **the search against a coarse full-replay grid** on real and constructed cases: the real
ORB-SLAM3 camera trajectory of ``tests/data`` (139 frames), and the constructed edge cases (both
arms 12 cm past the home's room along +x, a 0.5 m rise, a 0.4 m sideways move): per case and robot,
S at home, the search's S (the ``placement="search"`` verdict), its full replays and time, and the
best S of 45 full replays on the grid dx, dy in {-0.1, 0, +0.1} m, dz in {0, -0.05, ..., -0.20} m (no
yaw), with its time. Goal (issue 34): search >= grid - 2 points on every case.

Usage: python benchmarks/placement_search.py [--robots rm75,acone,r1pro] [--repeats 3] [--no-grid]
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

import robots
from vista_core.episode import ArmTrack, Episode, uniform_timestamps_ns
from vista_core.replay.alignment import Placement
from vista_core.replay.engine import score_episode
from vista_core.replay.placement import PlacementParams, RetimeParams, screener_for, search_placement
from vista_core.replay.room import sweep
from vista_core.replay.verdict import VerdictParams, verdict
from vista_core.synth.feasible import faster, joint_space_motion


def line(direction, dist_m: float, speed: float = 0.1, fps: float = 60.0) -> Episode:
    n = int(dist_m / speed * 1.5 * fps) + 1
    s = np.linspace(0, 1, n)
    s = s * s * (3 - 2 * s)
    arms = {a: ArmTrack(t_ns=uniform_timestamps_ns(n, fps), position=np.array([0.4, y, 0.3]) + np.outer(s * dist_m, direction),
                        quat_xyzw=np.tile([0, 0, 0, 1.0], (n, 1)), gripper_width=np.full(n, 0.05))
            for a, y in (("left", 0.2), ("right", -0.2))}
    return Episode("line", "bench", "synthetic", arms)


def real_orbslam3() -> Episode:
    """The real ORB-SLAM3 camera trajectory of tests/data (its README: source and licence), one arm."""
    rows = np.loadtxt(Path(__file__).resolve().parents[1] / "tests" / "data" / "orbslam3_camera_trajectory_rgbd.txt")
    n = len(rows)
    return Episode("orbslam3-rgbd", "bench", "slam_csv", {"right": ArmTrack(
        t_ns=uniform_timestamps_ns(n, 30.0), position=rows[:, 1:4], quat_xyzw=rows[:, 4:8], gripper_width=np.full(n, 0.05))})


GRID = [Placement((dx, dy, dz)) for dx, dy, dz in itertools.product((-0.1, 0.0, 0.1), (-0.1, 0.0, 0.1),
                                                                     (0.0, -0.05, -0.10, -0.15, -0.20))]


def search_against_grid(names: list[str]) -> bool:
    """Print the search against the grid on every case; True when search >= grid - 2 everywhere."""
    print("\nsearch against a 45-replay grid (dx, dy in +-0.1 m, dz 0..-0.2 m): goal search >= grid - 2")
    print(f"{'case':<22} {'robot':<6} {'S_home':>7} {'search S':>9} {'replays':>8} {'time s':>7} {'grid S':>7} "
          f"{'time s':>7}  {'ok':<3} search's placement / grid's")
    ok_all = True
    for name in names:
        emb = robots.load(name)
        room, _ = sweep(emb, "left", "+x", step_m=0.01, max_m=1.2)
        cases = {"real ORB-SLAM3 (139 f)": real_orbslam3(), "+x 12 cm past room": line([1.0, 0, 0], room + 0.12),
                 "rise 0.5 m": line([0, 0, 1.0], 0.5), "sideways 0.4 m": line([0, 1.0, 0], 0.4)}
        for label, ep in cases.items():
            t = time.perf_counter()
            v = verdict(ep, emb, params=VerdictParams(placement="search"))
            t_search = time.perf_counter() - t
            t = time.perf_counter()
            grid = [(score_episode(ep, emb, placement=p).S, p) for p in GRID]
            t_grid = time.perf_counter() - t
            g_s, g_p = max(grid, key=lambda x: x[0])
            ok = v.S_placed >= g_s - 2.0
            ok_all &= ok
            off = v.placement.offset_m
            print(f"{label:<22} {name:<6} {v.S_home:>7.1f} {v.S_placed:>9.1f} {v.n_replays:>8} {t_search:>7.1f} {g_s:>7.1f} "
                  f"{t_grid:>7.1f}  {'yes' if ok else 'NO':<3} ({off[0]:+.2f}, {off[1]:+.2f}, {off[2]:+.2f}) {v.placement.yaw_deg:+.0f} deg"
                  f" / ({g_p.offset_m[0]:+.2f}, {g_p.offset_m[1]:+.2f}, {g_p.offset_m[2]:+.2f})", flush=True)
    print(f"search >= grid - 2 on every case: {'yes' if ok_all else 'NO'}")
    return ok_all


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
    ap.add_argument("--no-grid", action="store_true", help="skip the search-against-grid comparison")
    args = ap.parse_args()
    print(f"{'robot':<7} {'ticks':>6} {'replay s':>9} {'search s':>9} {'ratio':>6} {'verdict s':>10} {'S_home':>7} {'S_placed':>9}  placement")
    for name in args.robots.split(","):
        emb = robots.load(name)
        room, _ = sweep(emb, "left", "+x", step_m=0.01, max_m=1.2)
        ep = line([1.0, 0, 0], room + 0.12)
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
    if not args.no_grid:
        search_against_grid(args.robots.split(","))


if __name__ == "__main__":
    main()
