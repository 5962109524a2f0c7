"""Re-scoring throughput: 100,000 catalog score rows re-scored from raw measures (no replay).

Times, on one synthetic catalog: reading the latest row per replay through DuckDB, the vectorised
re-score (``vista_core.ingest.rescore_table``), and the atomic Parquet write -- the work of the
``rescore`` flow -- against a row-wise baseline (``rescore_rows``: one Python ``rescore`` per row)
in the same run; then the whole ``rescore`` flow including Prefect's ephemeral API start-up.
Target (issue): 100,000 rows in under 5 s.

Usage: python benchmarks/rescore_throughput.py [--rows 100000]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pyarrow as pa

os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")


def synthetic_scores(n: int, rng) -> pa.Table:
    from vista_core.catalog.schema import SCORES

    now = datetime.now(timezone.utc)
    hashes = [f"h{i:07d}" for i in range(n // 3 + 1)]
    embs = ["rm75", "acone", "r1pro"]
    cols = {
        "episode_id": [hashes[i // 3] for i in range(n)], "content_hash": [hashes[i // 3] for i in range(n)],
        "embodiment": [embs[i % 3] for i in range(n)], "replay_hash": ["rh"] * n, "score_version": ["v0"] * n,
        "scorer_version": ["replay-1"] * n, "weights": [[1.0, 1.0, 1.0]] * n,
        "max_step_pos_m": rng.uniform(0, 0.1, n), "max_step_rot_deg": rng.uniform(0, 20, n),
        "min_collision_dist_m": rng.uniform(-0.01, 0.1, n), "max_track_pos_err_m": rng.uniform(0, 0.2, n),
        "max_track_rot_err_deg": rng.uniform(0, 40, n), "s_tc": np.zeros(n), "s_sr": np.zeros(n), "s_ef": np.zeros(n),
        "S": np.zeros(n), "min_collision_pair": [["a", "b"]] * n, "cause": ["x"] * n, "control_hz": np.full(n, 50.0),
        "n_ticks": np.full(n, 500), "diagnostics": [None] * n, "error": [None] * n, "run_id": ["bench"] * n,
        "scored_at": [now] * n,
    }
    return pa.table(cols).cast(SCORES)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=100_000)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="vista-rescore-"))
    os.environ.setdefault("PREFECT_HOME", str(tmp / "prefect"))
    from vista_core import ingest
    from vista_core.catalog.query import latest_replays
    from vista_core.catalog.store import Catalog
    from vista_core.scoring.aggregate import ScoreParams

    cat = Catalog(tmp / "catalog")
    cat.append("scores", synthetic_scores(args.rows, np.random.default_rng(0)), "bench")
    params = ScoreParams(weights=(0.5, 2.0, 0.5))
    t0 = time.perf_counter()
    table = latest_replays(cat)
    t1 = time.perf_counter()
    new = ingest.rescore_table(table, params, "bench")
    t2 = time.perf_counter()
    cat.append("scores", new, "bench")
    t3 = time.perf_counter()
    print(f"{table.num_rows} rows: read {t1 - t0:.2f} s, re-score {t2 - t1:.2f} s, write {t3 - t2:.2f} s -> total {t3 - t0:.2f} s")

    rows = table.to_pylist()
    t4 = time.perf_counter()
    ingest.rescore_rows(rows, params, "bench")
    t5 = time.perf_counter()
    print(f"baseline row-wise re-score of the same rows: {t5 - t4:.2f} s (vectorised is {(t5 - t4) / max(t2 - t1, 1e-9):.0f}x faster)")

    from flows.forms import Weights
    from flows.rescore import RescoreParameters, run_rescore

    for label, w in (("cold: Prefect's ephemeral API starts first", (1.5, 1.0, 0.5)), ("warm", (1.0, 1.5, 0.5))):
        t6 = time.perf_counter()
        stats = run_rescore(RescoreParameters(catalog=str(cat.root), weights=Weights.of(w)))
        print(f"the rescore flow, {label}: {stats['rescored']} rows in {time.perf_counter() - t6:.2f} s")
    print(f"target: {args.rows} rows in < 5 s -> {'met' if t3 - t0 < 5 else 'NOT met'} ({t3 - t0:.2f} s for the work)")


if __name__ == "__main__":
    main()
