"""Replay throughput: control ticks per second per core, per embodiment, with a time breakdown,
against a deliberately naive baseline run on the same trajectory in the same process.

Trajectory: 60 s, dual arm, smooth Lissajous motions of +-8 cm / +-20 deg around the start pose,
sampled at 60 Hz (replayed at 50 Hz control, 500 Hz physics).

"vista" is the replay as it runs (the compiled tick loop, vista_core/replay/native, where a C
compiler built it); "python" is the same replay in the Python loop it follows (VISTA_NATIVE=0).

Baseline ("naive"): one mink IK step per tick (no convergence loop, no velocity budget, no
collision avoidance), every physics substep followed by a full ``mj_forward``, and a distance query
for every self-collision pair every tick (no bounding-sphere prefilter).

Usage: python benchmarks/replay_throughput.py [--seconds 60] [--robots rm75,acone,r1pro] [--repeats 2]
Also prints a fidelity check (scores against querying every pair every tick) and the fixed cost of
one ``vista score`` run. Targets (issue 14): >= 2,500 ticks/s per core on rm75, >= 2,000 on acone
and r1pro, each >= 1.5x its naive baseline; a fresh `vista score` process's fixed cost <= 1.5 s.
"""

from __future__ import annotations

import argparse
import contextlib
import os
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


def _row(name: str, variant: str, rate: float, tm: dict[str, float], tail: str) -> str:
    return (f"{name:<7} {variant:<9} {rate:>8.0f} {100 * tm['ik'] / tm['total']:>6.1f} {100 * tm['physics'] / tm['total']:>7.1f} "
            f"{100 * tm['collision'] / tm['total']:>7.1f} {100 * tm['bookkeeping'] / tm['total']:>7.1f}  {tail}")


@contextlib.contextmanager
def python_loop():
    """Within: replays run the Python tick loop (``VISTA_NATIVE=0``); the setting is restored after."""
    before = os.environ.get("VISTA_NATIVE")
    os.environ["VISTA_NATIVE"] = "0"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("VISTA_NATIVE")
        else:
            os.environ["VISTA_NATIVE"] = before


def fidelity(robot_names: list[str]) -> float:
    """Largest score difference (points) between the replay as run and (a) the Python loop the
    compiled one follows, (b) every shortcut off (every self-collision pair queried every time), on
    the benchmark trajectory and two synthetic demonstrations, per robot."""
    from vista_core.replay.collisions import PairDistances
    from vista_core.synth.generate import SynthConfig, synth_episode

    eps = [trajectory(10.0)] + [synth_episode(s, SynthConfig(image_size=16)) for s in (1, 2)]
    worst = 0.0
    for name in robot_names:
        emb = robots.load(name)
        for ep in eps:
            fast = score_episode(ep, emb)
            with PairDistances.every_pair():
                ref = score_episode(ep, emb)
            with python_loop():
                py = score_episode(ep, emb)
            d_pairs = max(abs(fast.s_sr - ref.s_sr), abs(fast.s_ef - ref.s_ef), abs(fast.S - ref.S))
            d_py = max(abs(fast.s_sr - py.s_sr), abs(fast.s_ef - py.s_ef), abs(fast.S - py.S))
            worst = max(worst, d_pairs, d_py)
            print(f"  {name:<6} {ep.episode_id:<10} S {fast.S:6.2f} (Python loop {py.S:6.2f}, |dscore| {d_py:.1e}; "
                  f"all pairs every tick {ref.S:6.2f}, |dscore| {d_pairs:.1e})")
    return worst


def physics_c_ceiling(emb, control_hz: float = 50.0, physics_hz: float = 500.0, steps: int = 3000) -> float:
    """Control ticks per second the replay's physics alone allows, from MuJoCo's own timer of
    ``mj_step`` (C time, no Python): the bound on any implementation of the same replay."""
    from vista_core.replay.sim import JointServoSim

    sim = JointServoSim(emb, control_hz, physics_hz)
    m, d = sim.model, sim.data
    d.ctrl[:] = emb.home_qpos[sim.act_qpos]
    for _ in range(200):
        mujoco.mj_step(m, d)
    mujoco.mj_resetData(m, d)  # timers from here
    d.qpos[:] = emb.home_qpos
    d.ctrl[:] = emb.home_qpos[sim.act_qpos]
    for _ in range(steps):
        mujoco.mj_step(m, d)
    t = d.timer[mujoco.mjtTimer.mjTIMER_STEP]
    return 1.0 / (sim.substeps * t.duration / t.number)


def fixed_cost(name: str = "rm75") -> tuple[float, float, float]:
    """(wall seconds of one fresh ``vista score`` process on one synthetic demonstration, the
    demonstration's length (s), the replay's own seconds)."""
    import json
    import shutil
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

    tmp = Path(tempfile.mkdtemp(prefix="vista-fixed-"))
    try:
        ep = synth_episode(3, SynthConfig(image_size=16, n_waypoints=6))  # 11.5 s
        write_episodes([ep], "umi_zarr", tmp / "raw", "one", fps=30.0)
        vista = str(Path(sys.executable).parent / "vista")
        # as an installed copy runs: byte-compiled modules (written to a scratch folder here, whatever
        # PYTHONDONTWRITEBYTECODE says), the first run compiling them
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
        score = [vista, "score", str(tmp / "raw"), "--embodiment", name, "--json"]

        def timed(argv: list[str], run_env: dict[str, str], n: int) -> list[float]:
            """Wall seconds of ``n`` runs of ``argv`` (each must succeed; a score run must print JSON)."""
            out = []
            for _ in range(n):
                t = time.perf_counter()
                done = subprocess.run(argv, capture_output=True, text=True, check=True, env=run_env)
                out.append(time.perf_counter() - t)
                if argv[1:2] == ["score"]:
                    json.loads(done.stdout)
            return out

        walls = timed(score, env, 4)[1:]  # the first compiles the modules
        # the imports as the CLI makes them, MuJoCo without its windowing backend (MUJOCO_GL=disable)
        bare_env = {**env, "MUJOCO_GL": "disable"}
        n = 5
        imports = timed([sys.executable, "-c", "import vista_cli.main, vista_core.ingest, vista_core.formats.umi_zarr, "
                         "zarr, robots"], bare_env, n)
        libraries = timed([sys.executable, "-c", "import numpy, mujoco, zarr, fsspec, imagecodecs.numcodecs, yaml"],
                          bare_env, n)
        bare = timed([sys.executable, "-c", "pass"], bare_env, n)
        print(f"  interpreter start and the scoring path's imports alone: {min(imports):.2f} s; of that the interpreter "
              f"{min(bare):.2f} s, the third-party libraries it needs (numpy, MuJoCo, zarr with fsspec and imagecodecs' codecs, "
              f"PyYAML) {min(libraries) - min(bare):.2f} s and our own modules {min(imports) - min(libraries):.2f} s")
        from vista_core.formats.refs import list_refs, load_refs

        (_, item), = list(load_refs(list_refs(tmp / "raw")))
        replay = min(score_episode(item, robots.load(name)).timing_s["total"] for _ in range(3))
        return min(walls), ep.duration_s, replay
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def report_fixed_cost() -> None:
    wall, length, replay = fixed_cost()
    print(f"fixed cost of one fresh `vista score` process (a {length:.1f} s synthetic demonstration, rm75): {wall:.2f} s wall, "
          f"{replay:.2f} s of it the replay -> {wall - replay:.2f} s fixed (interpreter, imports, listing, reading, output; "
          f"target <= 1.5 s){'' if wall - replay <= 1.5 else '  ABOVE TARGET'}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--robots", default="rm75,acone,r1pro")
    ap.add_argument("--repeats", type=int, default=2, help="runs of each variant, interleaved (the fastest counts)")
    ap.add_argument("--fixed-cost-only", action="store_true", help="only the fixed cost of one `vista score` run")
    args = ap.parse_args()
    if args.fixed_cost_only:
        print(f"load {os.getloadavg()[0]:.2f}")
        report_fixed_cost()
        return
    ep = trajectory(args.seconds)
    names = args.robots.split(",")
    print(f"trajectory: {args.seconds:.0f} s dual-arm, 60 Hz samples -> 50 Hz control, 500 Hz physics; 1 core; "
          f"each variant run {args.repeats}x interleaved (vista, naive, vista, ...), fastest shown; load {os.getloadavg()[0]:.2f}\n"
          "(ticks/s: wall clock, as a run sees it; ticks per CPU second: this thread's own CPU time, what other "
          "tenants of a shared machine change least)\n")
    from vista_core.replay import native

    compiled = native.library() is not None
    print("vista: " + ("the compiled tick loop (vista_core/replay/native)" if compiled else
                       "THE PYTHON LOOP (no C compiler: the compiled loop could not be built)")
          + "; python: the same replay with VISTA_NATIVE=0 (the reference it follows)\n")
    print(f"{'robot':<7} {'variant':<9} {'ticks/s':>8} {'IK %':>6} {'phys %':>7} {'coll %':>7} {'book %':>7}  scores")
    ceilings, verdicts = [], []
    targets = {"rm75": 2500.0}
    for name in names:
        emb = robots.load(name)
        best_v = best_p = best_n = None
        cpu_v = float("inf")
        for _ in range(args.repeats):
            c = time.thread_time()
            ours = score_episode(ep, emb)
            cpu_v = min(cpu_v, time.thread_time() - c)
            if best_v is None or ours.timing_s["total"] < best_v.timing_s["total"]:
                best_v = ours
            with python_loop():
                py = score_episode(ep, emb)
            if best_p is None or py.timing_s["total"] < best_p.timing_s["total"]:
                best_p = py
            nv = naive(ep, emb)
            if best_n is None or nv["total"] < best_n["total"]:
                best_n = nv
        rate = best_v.n_ticks / best_v.timing_s["total"]
        prate = best_p.n_ticks / best_p.timing_s["total"]
        nrate = best_n["ticks"] / best_n["total"]
        print(_row(name, "vista", rate, best_v.timing_s, f"s_sr {best_v.s_sr:.1f} s_ef {best_v.s_ef:.1f}; "
                   f"{best_v.n_ticks / cpu_v:,.0f} ticks per CPU second"))
        print(_row(name, "python", prate, best_p.timing_s, f"s_sr {best_p.s_sr:.1f} s_ef {best_p.s_ef:.1f} "
                   f"(vista/python {rate / prate:.2f}x)"))
        print(_row(name, "naive", nrate, best_n, f"(ratio vista/naive {rate / nrate:.2f}x)"))
        ceilings.append((name, best_v.n_ticks / best_v.timing_s["physics"], physics_c_ceiling(emb)))
        target = targets.get(name, 2000.0)
        verdicts.append(f"{name} {rate:,.0f} ticks/s against {target:,.0f}: {'met' if rate >= target else 'NOT met'}; "
                        f"{rate / nrate:.2f}x naive against 1.5x: {'met' if rate / nrate >= 1.5 else 'NOT met'}")
    print("ceiling from the physics alone (10 substeps a tick, no IK, no distances): "
          + ", ".join(f"{n} {c:,.0f} ticks/s" for n, c, _ in ceilings))
    for name, _, c_rate in ceilings:
        print(f"  {name}: MuJoCo's own mj_step time (its timer) allows at most {c_rate:,.0f} ticks/s")
    print("targets: " + "; ".join(verdicts))
    print("\nfidelity: the compiled loop against the Python loop, and the distance-query skipping against every pair every tick")
    worst = fidelity(names)
    print(f"largest score difference: {worst:.1e} points (allowed: 1)")
    print()
    report_fixed_cost()
    print("\ntargets (issue 14): >= 2,500 ticks/s per core on rm75, >= 2,000 on acone and r1pro, each >= 1.5x its naive "
          "baseline, with IK to convergence, limits, avoidance, physics and every pair; fixed cost <= 1.5 s")


if __name__ == "__main__":
    main()
