"""Orchestration overhead of ingest_and_validate: 200 episodes x 3 embodiments.

Runs, in one process and on the same data:
1. the work alone -- the pre-check and replay scoring of every episode, serially, in-process
   (the batch-level vista_core calls the flow's tasks wrap);
2. the flow on a local Ray with 1 worker CPU;
3. the flow on a local Ray with 2 worker CPUs;
and prints total time, the time in scoring vs orchestration (flow minus work), and the speedup of
2 workers over 1. Episodes are short synthetic ones (about 3 s, 16 px video).

Usage: python benchmarks/flow_overhead.py [--episodes 200] [--batch-size 8]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--batch-size", type=int, default=25)
    ap.add_argument("--robots", default="rm75,acone,r1pro")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="vista-bench-"))
    os.environ.setdefault("PREFECT_HOME", str(tmp / "prefect"))
    os.environ.setdefault("RAY_TMPDIR", str(tmp / "ray"))
    from flows.ingest import IngestParameters, ingest_and_validate
    from vista_core import ingest
    from vista_core.precheck import PrecheckConfig
    from vista_core.replay.engine import ReplayParams
    from vista_core.scoring.aggregate import ScoreParams
    from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

    robots = args.robots.split(",")
    raw = tmp / "raw"
    cfg = SynthConfig(image_size=16, n_waypoints=1)
    t = time.perf_counter()
    for k in range(args.episodes):
        write_episodes([synth_episode(10_000 + k, cfg)], "fastumi_hdf5", raw, f"episode_{k}", fps=30.0)
    print(f"generated {args.episodes} episodes in {time.perf_counter() - t:.1f} s ({tmp})")

    t = time.perf_counter()
    refs = ingest.list_refs(raw)
    rows = ingest.precheck_batch(refs, PrecheckConfig(), "bench", ScoreParams())
    passed = [r for r, row in zip(refs, rows) if row["precheck_passed"]]
    n_replays = 0
    for emb in robots:
        n_replays += len(ingest.score_batch(passed, emb, ReplayParams(), ScoreParams(), "bench"))
    work = time.perf_counter() - t
    print(f"work alone (serial, in-process): {work:.1f} s for {len(refs)} pre-checks and {n_replays} replays")

    results = {}
    for cpus in (1, 2):
        cat = tmp / f"catalog-{cpus}"
        shutil.rmtree(cat, ignore_errors=True)
        t = time.perf_counter()
        stats = ingest_and_validate(IngestParameters(source=str(raw), catalog=str(cat), embodiments=robots,
                                                     batch_size=args.batch_size, ray_num_cpus=cpus))
        results[cpus] = time.perf_counter() - t
        assert stats["replays"] == n_replays, stats
        print(f"flow, {cpus} Ray worker CPU(s): {results[cpus]:.1f} s total; scoring {work / cpus:.1f} s ideal, "
              f"orchestration and start-up {results[cpus] - work / cpus:.1f} s")
    print(f"\nspeedup 2 workers vs 1: {results[1] / results[2]:.2f}x (ideal 2.00x on this 2-core machine)")
    print(f"overhead of the flow over the bare work on 1 worker: {results[1] - work:.1f} s ({100 * (results[1] - work) / work:.0f} %)")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
