"""What a Prefect-backed CLI command costs over the work, with a running Prefect server.

On ``--episodes`` short synthetic episodes (FastUMI HDF5, rm75), A B A B:

- A (baseline): ``vista score SOURCE --embodiment rm75 --jobs 1`` -- the work alone, no Prefect, no Ray;
- B: ``vista ingest SOURCE --catalog NEW --embodiment rm75`` with ``PREFECT_API_URL`` pointing at a
  ``prefect server start`` this script runs (temporary home and SQLite database, free loopback
  port): the same work through the flow, a local Ray and the catalog + report;
- B': the same with ``--runner ray`` (a local Ray even for a few episodes; ``auto``, the default,
  runs at most 8 episodes in the flow's own process);
- C (once, for comparison): the same ingest without a server (Prefect's temporary one).

Printed: each run's wall time, the medians, B - A (the target: <= 5 s), B / A and B' - A.

Usage: python benchmarks/cli_server_overhead.py [--episodes 3] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from local_services import BIN, prefect_server


def timed(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        base = {**os.environ, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1", "PREFECT_HOME": str(root / "home")}
        base.pop("PREFECT_API_URL", None)
        subprocess.run([str(BIN / "vista"), "synth", str(root / "raw"), "--episodes", str(args.episodes), "--size", "16",
                        "--waypoints", "1"], env=base, check=True, capture_output=True)
        server_env = {**base, "PREFECT_API_DATABASE_CONNECTION_URL": f"sqlite+aiosqlite:///{root / 'p.db'}",
                      "PREFECT_UI_ENABLED": "false"}
        with prefect_server(server_env, timeout_s=180) as api:
            with_server = {**base, "PREFECT_API_URL": api}
            score = [str(BIN / "vista"), "score", str(root / "raw"), "--embodiment", "rm75", "--jobs", "1"]
            ingest = [str(BIN / "vista"), "ingest", str(root / "raw"), "--embodiment", "rm75", "--catalog"]
            a, b, r = [], [], []
            for k in range(args.repeats):
                a.append(timed(score, base))
                b.append(timed([*ingest, str(root / f"cat{k}")], with_server))
                r.append(timed([*ingest, str(root / f"cat-ray{k}"), "--runner", "ray"], with_server))
                print(f"round {k + 1}: score {a[-1]:.1f} s, ingest with a server {b[-1]:.1f} s (on Ray: {r[-1]:.1f} s)", flush=True)
            c = timed([str(BIN / "vista"), "ingest", str(root / "raw"), "--catalog", str(root / "cat-ephemeral"),
                       "--embodiment", "rm75"], base)
    ma, mb, mr = statistics.median(a), statistics.median(b), statistics.median(r)
    print(f"\n{args.episodes} episodes on rm75 (load {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs):")
    print(f"  vista score (the work alone)        median {ma:5.1f} s")
    print(f"  vista ingest, running server        median {mb:5.1f} s   +{mb - ma:.1f} s over the work "
          f"({mb / ma:.2f}x; target +5 s)")
    print(f"  vista ingest --runner ray, server   median {mr:5.1f} s   +{mr - ma:.1f} s (a local Ray for a few episodes)")
    print(f"  vista ingest, no server (temporary)        {c:5.1f} s   +{c - ma:.1f} s")


if __name__ == "__main__":
    main()
