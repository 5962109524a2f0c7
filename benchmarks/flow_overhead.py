"""Orchestration overhead of ``ingest_and_validate`` at corpus scale, and the driver's memory.

On the same generated corpus (short synthetic dual-arm episodes, FastUMI HDF5 files, 16 px video):

1. the work alone: ``vista_core.ingest.validate_batch`` over the corpus (or its first
   ``--baseline-episodes``; every distinct base is among them) on ``--cpus`` forked processes --
   what the flow's tasks run (read once, pre-check, continuity, a replay per robot) on the same
   CPUs without Prefect or Ray (this machine's two cores give ~1.7x one core, not 2x); measured
   again after the flows, which are held to the mean of the two (a shared machine drifts);
2. the flow on a one-episode source (Prefect's API server, a local Ray, the report: the fixed
   start-up cost of any run);
3. the flow on the whole corpus with a local Ray of ``--cpus`` worker CPUs;
4. the flow on the whole corpus again, against a Prefect API server and a Ray head node that are
   already running (``prefect server start``, ``ray start --head``: the scaled-out setup of
   docker/compose.yaml, where they outlive every run), their start-up not counted;
5. optionally (``--big N``) the flow on N more episodes against the same running services (the
   distinct bases repeated with small offsets, so every episode is its own), without a serial
   baseline: its cost per episode, and its driver's peak RSS against run 4's.

Each flow runs in a child process, which reports its wall time, its summary and its peak RSS (the
driver's; Ray's workers and Prefect's server are other processes). Printed: the work per episode,
the orchestration share ``(flow - work / cpus) / flow``, the driver's peak RSS per run, and a
projection for 100,000 trajectories on 64 cores from the measured per-episode work.

Usage: python benchmarks/flow_overhead.py [--episodes 2000] [--seconds 1.0] [--cpus 2] [--big 10000]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("MUJOCO_GL", "disable")
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")  # a loaded 2-core machine
ROOT = Path(__file__).resolve().parents[1]


def generate(out: Path, n: int, seconds: float, distinct: int = 40) -> None:
    """``n`` episodes of ``seconds`` each: ``distinct`` rendered synthetic demonstrations, each reused
    with a small rigid offset (0.1 mm steps) so every file has its own content."""
    import numpy as np

    from vista_core.episode import ArmTrack, ArrayFrames, CameraStream, Episode
    from vista_core.synth.generate import SynthConfig, synth_episode
    from vista_core.formats import fastumi_hdf5

    out.mkdir(parents=True, exist_ok=True)
    bases = []
    for k in range(min(distinct, n)):
        ep = synth_episode(10_000 + k, SynthConfig(image_size=16, n_waypoints=1))
        m = min(ep.n_samples, int(round(seconds * 30.0)) + 1)
        arms = {a: ArmTrack(t_ns=t.t_ns[:m], position=t.position[:m], quat_xyzw=t.quat_xyzw[:m],
                            gripper_width=None if t.gripper_width is None else t.gripper_width[:m]) for a, t in ep.arms.items()}
        cams = {c: CameraStream(frames=ArrayFrames(s.frames.read(list(range(m)))), t_ns=s.t_ns[:m], intrinsics=s.intrinsics)
                for c, s in ep.cameras.items()}
        bases.append((ep, arms, cams))
    for i in range(n):
        ep, arms, cams = bases[i % len(bases)]
        shift = np.array([1e-4 * (i // len(bases)), 0.0, 0.0])
        moved = {a: ArmTrack(t_ns=t.t_ns, position=t.position + shift, quat_xyzw=t.quat_xyzw, gripper_width=t.gripper_width)
                 for a, t in arms.items()}
        fastumi_hdf5.write(Episode(f"episode_{i}", "bench", "fastumi_hdf5", moved, cams), out / f"episode_{i:06d}.hdf5", fps=30.0)


def _work_share(spec: tuple[str, list[str], int, int, int, int]) -> tuple[float, int, float]:
    """One process's share of the baseline, every ``jobs``-th batch from ``k``: (wall s, replays, CPU s)."""
    import robots
    from vista_core import ingest
    from vista_core.precheck import PrecheckConfig
    from vista_core.replay.engine import ReplayParams
    from vista_core.scoring.aggregate import ScoreParams

    raw, robots_, batch, limit, k, jobs = spec
    refs = sorted(ingest.list_refs(raw), key=lambda r: r.episode_id)[:limit]
    folders = [str(robots.resolve(r)) for r in robots_]
    t, c = time.perf_counter(), time.process_time()
    replays = 0
    for i in list(range(0, len(refs), batch))[k::jobs]:
        res = ingest.validate_batch(refs[i:i + batch], folders, PrecheckConfig(), ReplayParams(), ScoreParams(), "bench")
        replays += len(res.score_rows)
    return time.perf_counter() - t, replays, time.process_time() - c


def work_alone(raw: Path, robots_: list[str], batch: int, limit: int, jobs: int) -> tuple[float, int, float]:
    """Wall time of the first ``limit`` episodes' work on ``jobs`` forked processes (the same CPUs
    as the flow, no orchestrator: what the machine itself gives when both cores work), the replays,
    and the CPU seconds of that work (its processes' own, listing and imports excluded)."""
    from multiprocessing import get_context

    specs = [(str(raw), robots_, batch, limit, k, jobs) for k in range(jobs)]
    t = time.perf_counter()
    with get_context("fork").Pool(jobs) as pool:
        parts = pool.map(_work_share, specs)
    return time.perf_counter() - t, sum(p[1] for p in parts), sum(p[2] for p in parts)


def child(spec: dict) -> None:
    """Run one flow; print its wall time, summary and this process's peak RSS as JSON."""
    sys.path.insert(0, str(ROOT))
    from flows.ingest import IngestParameters, run_ingest

    t = time.perf_counter()
    stats = run_ingest(IngestParameters(source=spec["source"], catalog=spec["catalog"], embodiments=spec["robots"],
                                                 batch_size=spec["batch"], ray_num_cpus=spec["cpus"],
                                                 ray_address=spec.get("ray_address", "")))
    wall = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB (Linux)
    print("RESULT " + json.dumps({"wall": wall, "stats": stats, "rss_mib": rss}))


def run_flow(tmp: Path, source: Path, name: str, robots_: list[str], batch: int, cpus: int,
             service: dict | None = None) -> dict:
    spec = {"source": str(source), "catalog": str(tmp / f"catalog-{name}"), "robots": robots_, "batch": batch, "cpus": cpus}
    # one Prefect home for every run, as a user has: its database is created by the first run only
    env = {**os.environ, "PREFECT_HOME": str(tmp / "prefect"), "RAY_TMPDIR": str(tmp / "ray")}
    if service is not None:  # a running API server and Ray cluster
        env["PREFECT_API_URL"] = service["api_url"]
        spec.update(ray_address=service["ray_address"], cpus=None)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tree_cpu(service["token"]) if service is not None else contextlib.nullcontext({}) as tree:
        out = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True,
                             env=env, cwd=ROOT)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise SystemExit(f"flow {name} failed:\n{out.stderr[-3000:]}")
    result = json.loads(line[len("RESULT "):])
    result["driver_cpu"] = r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime  # its whole process: start-up too
    if service is not None:  # the server, the Ray node and its workers
        result["services_cpu"] = tree["cpu"]
    return result


def own_cpu(token: str) -> dict[int, float]:
    """CPU seconds (user + system) of each process whose environment carries ``token`` (the
    services' processes and the Ray workers they start), by pid."""
    from vista_cli import reaper

    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for pid in reaper.marked(token, set()):
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:  # gone since
            continue
        out[pid] = (int(fields[11]) + int(fields[12])) / tick
    return out


@contextlib.contextmanager
def tree_cpu(token: str, every_s: float = 0.2):
    """Yields a dict whose ``"cpu"`` is, on exit, the CPU seconds the ``token`` processes spent
    inside the block. Sampled every ``every_s``: Ray's workers exit at the end of each job and
    nobody accounts for them (the raylet does not reap them into its children's times), so each
    process's last sample counts (a worker's last ``every_s`` at most is missed)."""
    first = own_cpu(token)
    last = dict(first)
    done = threading.Event()

    def sample() -> None:
        while not done.wait(every_s):
            last.update(own_cpu(token))

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    out: dict[str, float] = {}
    try:
        yield out
    finally:
        done.set()
        th.join()
        last.update(own_cpu(token))
        out["cpu"] = sum(v - first.get(pid, 0.0) for pid, v in last.items())


@contextlib.contextmanager
def services(tmp: Path, cpus: int):
    """A Prefect API server and a Ray head node of ``cpus`` CPUs, started here and ended on exit
    (every process they start carries this token: ended exactly, not with ``ray stop``)."""
    import uuid

    from local_services import BIN, free_port, prefect_server
    from vista_cli import reaper

    token = uuid.uuid4().hex
    env = {**os.environ, reaper.TOKEN_ENV: token, "PREFECT_HOME": str(tmp / "prefect-server"),
           "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "RAY_USAGE_STATS_ENABLED": "0", "PYTHONPATH": str(ROOT)}
    env.pop("RAY_ADDRESS", None)
    ray_port = free_port()
    ray_tmp = Path(tempfile.mkdtemp(prefix="vfb", dir="/tmp"))  # short: Ray's socket paths
    t = time.perf_counter()
    try:
        with prefect_server(env, cwd=ROOT) as url:
            head = subprocess.run([str(BIN / "ray"), "start", "--head", f"--port={ray_port}", "--node-ip-address=127.0.0.1",
                                   f"--num-cpus={cpus}", "--num-gpus=0", f"--temp-dir={ray_tmp}", "--include-dashboard=false",
                                   "--disable-usage-stats"], env=env, capture_output=True, text=True, cwd=ROOT)
            if head.returncode != 0:
                raise SystemExit(f"ray start --head failed: {head.stderr[-2000:]}")
            print(f"services: a Prefect API server and a Ray head node ({cpus} CPUs) up in {time.perf_counter() - t:.0f} s "
                  "(not counted below: a deployment keeps them running)")
            yield {"api_url": url, "ray_address": f"127.0.0.1:{ray_port}", "token": token}
    finally:
        reaper.sweep(token, {os.getpid()}, grace_s=10.0)
        shutil.rmtree(ray_tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=1.0, help="length of each episode (s)")
    ap.add_argument("--batch-size", type=int, default=None, help="episodes per task (default: the flow's automatic size)")
    ap.add_argument("--cpus", type=int, default=2)
    ap.add_argument("--robots", default="rm75,acone,r1pro")
    ap.add_argument("--baseline-episodes", type=int, default=0,
                    help="episodes the baseline runs (the first N; default: all of --episodes)")
    ap.add_argument("--big", type=int, default=0, help="also run the flow on this many episodes (no serial baseline)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(json.loads(args.child))
    robots_ = args.robots.split(",")
    tmp = Path(tempfile.mkdtemp(prefix="vista-flow-bench-"))
    try:
        t = time.perf_counter()
        raw = tmp / "raw"
        generate(raw, args.episodes, args.seconds)
        generate(tmp / "one", 1, args.seconds)
        print(f"generated {args.episodes} episodes of {args.seconds:.1f} s in {time.perf_counter() - t:.0f} s; "
              f"robots {','.join(robots_)}; load {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
        n_base = min(args.episodes, args.baseline_episodes or args.episodes)
        sample, sample_replays, sample_cpu = work_alone(raw, robots_, 20, n_base, args.cpus)
        if sample_replays == 0:
            raise SystemExit(f"no generated episode passed the pre-check (--seconds {args.seconds} too short?)")
        per_ep = sample * args.cpus / n_base  # CPU-seconds per episode with every core busy
        work, replays = per_ep * args.episodes, sample_replays * args.episodes // n_base
        print(f"work alone (no orchestrator, {args.cpus} forked processes, the first {n_base} episodes): {sample:.1f} s, "
              f"{sample_replays} replays -> {1000 * per_ep:.0f} CPU-ms per episode "
              f"({1000 * sample * args.cpus / max(sample_replays, 1):.0f} per replay); {work / args.cpus:.1f} s for all "
              f"{args.episodes} on {args.cpus} CPUs")
        start = run_flow(tmp, tmp / "one", "one", robots_, args.batch_size, args.cpus)
        print(f"flow start-up (one episode): {start['wall']:.1f} s; driver peak RSS {start['rss_mib']:.0f} MiB")
        full = run_flow(tmp, raw, "full", robots_, args.batch_size, args.cpus)
        assert full["stats"]["replays"] == replays, full["stats"]
        ideal = work / args.cpus
        share = (full["wall"] - ideal) / full["wall"]
        print(f"flow, {args.episodes} episodes on {args.cpus} Ray worker CPUs: {full['wall']:.1f} s "
              f"({full['stats']['tasks']} tasks); ideal {ideal:.1f} s -> orchestration {full['wall'] - ideal:.1f} s "
              f"= {100 * share:.1f} % of the wall time (start-up included; {100 * (full['wall'] - ideal - start['wall']) / full['wall']:.1f} % without it); "
              f"driver peak RSS {full['rss_mib']:.0f} MiB")
        print()
        big_raw = tmp / "big"
        if args.big:
            t = time.perf_counter()
            generate(big_raw, args.big, args.seconds)
            print(f"generated {args.big} more episodes for the --big run in {time.perf_counter() - t:.0f} s")
        with services(tmp, args.cpus) as svc:
            one = run_flow(tmp, tmp / "one", "svc-one", robots_, args.batch_size, args.cpus, svc)
            served = run_flow(tmp, raw, "svc-full", robots_, args.batch_size, args.cpus, svc)
            assert served["stats"]["replays"] == replays, served["stats"]
            big = run_flow(tmp, big_raw, "svc-big", robots_, args.batch_size, args.cpus, svc) if args.big else None
        # the same baseline again, after the flows: a shared machine's speed drifts over minutes, so
        # the flows are held to the mean of the baseline before and after them, and both are shown
        again, _, again_cpu = work_alone(raw, robots_, 20, n_base, args.cpus)
        cpu_ep = (sample_cpu + again_cpu) / 2 / n_base
        per_ep2 = again * args.cpus / n_base
        mean_ep = (per_ep + per_ep2) / 2
        ideal = mean_ep * args.episodes / args.cpus
        print(f"work alone again, after the flows: {again:.1f} s -> {1000 * per_ep2:.0f} CPU-ms per episode "
              f"({100 * (per_ep2 / per_ep - 1):+.1f} % against the first); the flows below are held to the mean, "
              f"{1000 * mean_ep:.0f} CPU-ms per episode. In CPU time (the processes' own seconds, which other tenants "
              f"move less): {1000 * sample_cpu / n_base:.0f} and {1000 * again_cpu / n_base:.0f} CPU-ms per episode")

        def cpu_share(run: dict, n: int) -> str:
            """Orchestration in CPU time: everything the run's processes spent beyond the work's own."""
            spent = run["driver_cpu"] + run["services_cpu"]
            return (f"CPU: {spent:.1f} s in all (driver {run['driver_cpu']:.1f} s, server + Ray + workers "
                    f"{run['services_cpu']:.1f} s) against the work's {cpu_ep * n:.1f} s -> orchestration "
                    f"{100 * (spent - cpu_ep * n) / spent:.1f} % of the CPU time")

        def share(wall: float, n: int) -> str:
            """Orchestration share of a run of ``n`` episodes: against the mean baseline (and each)."""
            of = [(wall - e * n / args.cpus) / wall for e in (mean_ep, per_ep, per_ep2)]
            return (f"ideal {mean_ep * n / args.cpus:.1f} s -> orchestration {wall - mean_ep * n / args.cpus:.1f} s = "
                    f"{100 * of[0]:.1f} % of the wall time ({100 * of[1]:.1f} % / {100 * of[2]:.1f} % against the "
                    f"baseline before / after)")

        print(f"flow against the running server and cluster: one episode {one['wall']:.1f} s; {args.episodes} episodes "
              f"{served['wall']:.1f} s ({served['stats']['tasks']} tasks, nodes used {served['stats'].get('nodes_used')}); "
              f"{share(served['wall'], args.episodes)} (target: under 10 %); {cpu_share(served, args.episodes)}; "
              f"driver peak RSS {served['rss_mib']:.0f} MiB")
        rate = args.episodes / served["wall"]  # at scale the server and cluster run: the projection's rate
        if big is not None:
            assert big["stats"]["replays"] == args.big * len(robots_), big["stats"]
            print(f"flow, {args.big} episodes, against the same server and cluster: {big['wall']:.1f} s = "
                  f"{1000 * big['wall'] / args.big:.1f} ms per episode ({big['stats']['tasks']} tasks); "
                  f"{share(big['wall'], args.big)}; {cpu_share(big, args.big)}; driver peak RSS {big['rss_mib']:.0f} MiB = "
                  f"{big['rss_mib'] / served['rss_mib']:.2f}x the {args.episodes}-episode run's (allowed: 1.2x)")
            rate = args.big / big["wall"]
        # projection: the measured per-core rate (against running services; the --big run's where
        # given), scaled to 64 cores (the same orchestration share)
        hours = 100_000 / (rate * 64 / args.cpus) / 3600
        print(f"\nprojection: 100,000 trajectories of {args.seconds:.1f} s x {len(robots_)} robots on 64 cores of this "
              f"machine: {hours:.2f} h ({rate / args.cpus:.2f} episodes/s per core measured)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
