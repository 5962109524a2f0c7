"""Orchestration overhead of ``ingest_and_validate`` at corpus scale, and the driver's memory.

On the same generated corpus (short synthetic dual-arm episodes, FastUMI HDF5 files, 16 px video),
against **the work alone**: ``vista_core.ingest.validate_batch`` over the corpus (or its first
``--baseline-episodes``; every distinct base is among them) on ``--cpus`` forked processes -- what
the flow's tasks run (read once, pre-check, continuity, a replay per robot) on the same CPUs
without Prefect or Ray (this machine's two cores give ~1.7x one core, not 2x).

A shared machine's speed drifts by 20 % over minutes, more than the overhead measured, so the
baseline runs between the flows, ``B  flow  B  flow  B``, and each flow is
held to the mean of the two baselines around it (a linear drift cancels; the spread of the two
repetitions is printed).

1. cold: the flow on a one-episode source and on the whole corpus with Prefect's temporary API
   server and a local Ray started by the run itself (what a first ``vista ingest`` pays);
2. against a Prefect API server and a Ray head node that are already running (``prefect server
   start``, ``ray start --head``: the scaled-out setup of docker/compose.yaml, where they outlive
   every run; their start-up not counted): a one-episode run, then the whole corpus twice, each
   run's tasks fresh Ray tasks on the cluster (as Ray gives every job), between the baselines.
   The baselines run beside the idle services; what those use is measured and printed (a
   deployment runs them whether or not a run does);
3. optionally (``--big N``) the flow on N more episodes against the same services (the distinct
   bases repeated with small offsets, so every episode is its own), between two baselines of the
   2,000: its cost per episode, and its driver's peak RSS against the 2,000-episode runs'.

The drift on this machine can also be fast, so each run is measured against itself too: every task reports the CPU seconds its
thread spent on the work (``work_cpu_s``: reading, pre-check, replays; not Prefect, Ray or the
catalog write), and ``1 - work_cpu_s / (cpus x wall)`` is the share of the CPUs' wall time that
went to anything else -- the driver's start and end, Prefect's task engine, dispatch, a worker
waiting for the last task, the services, other tenants. The target is held to it with the idle
services' draw (measured beside the baselines) taken out of the CPUs' time, ``1 - work_cpu_s /
((cpus - idle) x wall)``, as the shares against the baselines leave it out (the baselines run beside
the same idle services); the share with it counted is printed beside. Its CPU-ms per episode,
printed beside the baselines', shows whether the work itself ran slower in the workers.

Each flow runs in a child process, which reports its wall time, its summary and its peak RSS (the
driver's; Ray's workers and Prefect's server are other processes). Printed: the work per episode,
the orchestration share ``(flow - work / cpus) / flow`` of the wall time and of the CPU time, the
driver's peak RSS per run, and a projection for 100,000 trajectories on 64 cores.

Usage: python benchmarks/flow_overhead.py [--episodes 2000] [--seconds 1.0] [--cpus 2] [--big 10000]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import secrets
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
                                        compute={"batch_size": spec["batch"], "ray_num_cpus": spec["cpus"],
                                                 "ray_address": spec.get("ray_address", "")}))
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
        env["RAY_AUTH_TOKEN"] = service["ray_auth_token"]  # the cluster's: every driver needs it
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
           "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "RAY_USAGE_STATS_ENABLED": "0", "PYTHONPATH": str(ROOT),
           "RAY_prestart_worker_first_driver": "0"}  # as the README's scale-out commands and docker/compose.yaml
    env.pop("RAY_ADDRESS", None)
    # Ray refuses `ray start` without an authentication token; the head and every run share this one
    env.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(32))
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
            yield {"api_url": url, "ray_address": f"127.0.0.1:{ray_port}", "token": token,
                   "ray_auth_token": env["RAY_AUTH_TOKEN"]}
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
    n = args.episodes
    tmp = Path(tempfile.mkdtemp(prefix="vista-flow-bench-"))
    try:
        t = time.perf_counter()
        raw = tmp / "raw"
        generate(raw, n, args.seconds)
        generate(tmp / "one", 1, args.seconds)
        print(f"generated {n} episodes of {args.seconds:.1f} s in {time.perf_counter() - t:.0f} s; "
              f"robots {','.join(robots_)}; load {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
        n_base = min(n, args.baseline_episodes or n)
        replays_box: list[int] = []

        def baseline(label: str, token: str | None = None) -> dict:
            """One run of the work alone: CPU-ms per episode by wall (x cpus) and by own CPU time."""
            with tree_cpu(token) if token else contextlib.nullcontext({}) as tree:
                wall, reps, cpu = work_alone(raw, robots_, 20, n_base, args.cpus)
            if reps == 0:
                raise SystemExit(f"no generated episode passed the pre-check (--seconds {args.seconds} too short?)")
            replays_box.append(reps * n // n_base)
            b = {"wall": wall, "ep": wall * args.cpus / n_base, "cpu_ep": cpu / n_base, "idle_cpu": tree.get("cpu", 0.0)}
            extra = (f"; the idle services beside it used {b['idle_cpu']:.1f} CPU-s = "
                     f"{b['idle_cpu'] / wall:.3f} of a core" if token else "")
            print(f"  baseline {label}: {wall:.1f} s -> {1000 * b['ep']:.0f} CPU-ms per episode by the wall "
                  f"({1000 * b['cpu_ep']:.0f} in the processes' own CPU time){extra}")
            return b

        def share(run: dict, before: dict, after: dict, episodes: int = n) -> dict:
            """Orchestration shares of ``run`` against the mean of the baselines around it."""
            ep = (before["ep"] + after["ep"]) / 2
            cpu_ep = (before["cpu_ep"] + after["cpu_ep"]) / 2
            ideal = ep * episodes / args.cpus
            out = {"wall": run["wall"], "ideal": ideal, "share": (run["wall"] - ideal) / run["wall"]}
            if "services_cpu" in run:
                spent = run["driver_cpu"] + run["services_cpu"]
                out.update(spent=spent, work_cpu=cpu_ep * episodes, cpu_share=(spent - cpu_ep * episodes) / spent)
            return out

        def in_run(run: dict, idle: float = 0.0) -> float:
            """The share of the CPUs' wall time that went to anything but the work, from the run alone:
            1 - (the CPU seconds the tasks' threads spent on the work) / ((cpus - idle) x wall), where
            ``idle`` is the part of a core the idle services take whether or not a run happens (0:
            counted against the run; the baselines run beside them, so the shares against the
            baselines leave them out)."""
            return 1.0 - run["stats"]["work_cpu_s"] / ((args.cpus - idle) * run["wall"])

        def line(name: str, run: dict, sh: dict) -> str:
            cpu = (f"; CPU {sh['spent']:.1f} s against the work's {sh['work_cpu']:.1f} s = {100 * sh['cpu_share']:.1f} %"
                   if "spent" in sh else "")
            work = run["stats"]["work_cpu_s"]
            return (f"  {name}: {run['wall']:.1f} s ({run['stats']['tasks']} tasks, driver peak RSS "
                    f"{run['rss_mib']:.0f} MiB); ideal {sh['ideal']:.1f} s -> orchestration {100 * sh['share']:.1f} % of "
                    f"the wall time{cpu}\n    in the run itself: the tasks' work {work:.1f} CPU-s "
                    f"({1000 * work / run['stats']['listed']:.0f} CPU-ms per episode) of {args.cpus} x {run['wall']:.1f} s "
                    f"-> orchestration {100 * in_run(run):.1f} %")

        print("cold (Prefect's temporary API and a local Ray, started by the run itself):")
        b0 = baseline("before")
        start = run_flow(tmp, tmp / "one", "one", robots_, args.batch_size, args.cpus)
        full = run_flow(tmp, raw, "full", robots_, args.batch_size, args.cpus)
        assert full["stats"]["replays"] == replays_box[0], full["stats"]
        print(f"  one episode: {start['wall']:.1f} s (the start-up of any cold run)")
        big_raw = tmp / "big"
        if args.big:
            t = time.perf_counter()
            generate(big_raw, args.big, args.seconds)
            print(f"generated {args.big} more episodes for the --big run in {time.perf_counter() - t:.0f} s")
        with services(tmp, args.cpus) as svc:
            print("against the running server and cluster (B flow B flow B):")
            one = run_flow(tmp, tmp / "one", "svc-one", robots_, args.batch_size, args.cpus, svc)
            print(f"  one episode: {one['wall']:.1f} s")
            b1 = baseline("1", svc["token"])
            print(line("cold, whole corpus", full, share(full, b0, b1)))
            runs: list[tuple[dict, dict]] = []
            bs = [b1]
            for k in range(2):
                r = run_flow(tmp, raw, f"svc-{k}", robots_, args.batch_size, args.cpus, svc)
                assert r["stats"]["replays"] == replays_box[0], r["stats"]
                bs.append(baseline(str(k + 2), svc["token"]))
                sh = share(r, bs[-2], bs[-1])
                runs.append((r, sh))
                print(line(f"{n} episodes", r, sh))
            big = None
            if args.big:
                big = run_flow(tmp, big_raw, "svc-big", robots_, args.batch_size, args.cpus, svc)
                assert big["stats"]["replays"] == args.big * len(robots_), big["stats"]
                bs.append(baseline("after the big run", svc["token"]))
        idle = sum(b["idle_cpu"] for b in bs) / sum(b["wall"] for b in bs)
        print(f"\nthe services idle (Prefect server, Ray daemons): {idle:.3f} of a core "
              f"= {100 * idle / args.cpus:.1f} % of {args.cpus} CPUs, measured beside the baselines (so inside them)")
        shares = [sh["share"] for _, sh in runs]
        cpu = [sh["cpu_share"] for _, sh in runs]
        mine = [in_run(r) for r, _ in runs]
        net = [in_run(r, idle) for r, _ in runs]
        mean = sum(shares) / len(shares)
        print(f"{n} episodes, in the runs themselves: orchestration {100 * sum(net) / len(net):.1f} % of "
              f"the CPU time the idle services leave (runs: {', '.join(f'{100 * x:.1f}' for x in net)} %; target: under 10 %)"
              f", {100 * sum(mine) / len(mine):.1f} % of the CPUs' wall time with the idle services counted too "
              f"(runs: {', '.join(f'{100 * x:.1f}' for x in mine)} %)\n  against the baselines: {100 * mean:.1f} % of "
              f"the wall time (runs: {', '.join(f'{100 * x:.1f}' for x in shares)} %), "
              f"{100 * sum(cpu) / len(cpu):.1f} % of the CPU time; with the idle services counted too: "
              f"{100 * (mean + idle / args.cpus):.1f} %")
        rss = max(r["rss_mib"] for r, _ in runs)
        rate = n / (sum(r["wall"] for r, _ in runs) / len(runs))
        if big is not None:
            sh = share(big, bs[-2], bs[-1], args.big)
            print(f"flow, {args.big} episodes: {big['wall']:.1f} s = {1000 * big['wall'] / args.big:.1f} ms per "
                  f"episode ({big['stats']['tasks']} tasks); orchestration in the run itself "
                  f"{100 * in_run(big, idle):.1f} % ({100 * in_run(big):.1f} % with the idle services counted), "
                  f"{100 * sh['share']:.1f} % of the wall time against the baselines, "
                  f"{100 * sh['cpu_share']:.1f} % of the CPU time; driver peak RSS {big['rss_mib']:.0f} MiB = "
                  f"{big['rss_mib'] / rss:.2f}x the {n}-episode runs' largest ({rss:.0f} MiB; allowed: 1.2x)")
            rate = args.big / big["wall"]
        # projection: the measured per-core rate (fresh workers against running services; the --big
        # run's where given), scaled to 64 cores (the same orchestration share)
        hours = 100_000 / (rate * 64 / args.cpus) / 3600
        print(f"\nprojection: 100,000 trajectories of {args.seconds:.1f} s x {len(robots_)} robots on 64 cores of this "
              f"machine: {hours:.2f} h ({rate / args.cpus:.2f} episodes/s per core measured)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
