"""DuckDB over the catalog: views ``episodes``, ``scores``, ``selections`` (latest row per key) and ``cross_scores``
(S_cross per episode and score version: the mean of S over the embodiments scored)."""

from __future__ import annotations

from collections import Counter
from typing import Any

from vista_core.catalog.store import Catalog


def connect(catalog: Catalog):
    import duckdb

    con = duckdb.connect()
    con.execute(f"CREATE VIEW episodes AS SELECT * FROM {catalog.sql_source('episodes')}")
    con.execute(f"CREATE VIEW scores AS SELECT * FROM {catalog.sql_source('scores')}")
    con.execute(f"CREATE VIEW selections AS SELECT * FROM {catalog.sql_source('selections')}")
    con.execute("""CREATE VIEW cross_scores AS
        SELECT content_hash, score_version, any_value(episode_id) AS episode_id, avg("S") AS S_cross,
               count(*) AS n_embodiments, list(embodiment ORDER BY embodiment) AS embodiments
        FROM scores GROUP BY content_hash, score_version""")
    return con


def query(catalog: Catalog, sql: str):
    """Run ``sql`` against the views; returns a pyarrow Table."""
    con = connect(catalog)
    try:
        return con.sql(sql).to_arrow_table()
    finally:
        con.close()


def latest_replays(catalog: Catalog):
    """One score row per replay (content_hash, embodiment, replay_hash): the most recent of any score
    version -- its raw measures are what re-scoring needs. A pyarrow Table in the scores schema."""
    con = connect(catalog)
    try:
        return con.sql("""SELECT * EXCLUDE (_r) FROM (SELECT *, row_number() OVER (
            PARTITION BY content_hash, embodiment, replay_hash ORDER BY scored_at DESC) AS _r FROM scores) WHERE _r = 1""").to_arrow_table()
    finally:
        con.close()


def known_state(catalog: Catalog) -> tuple[dict[str, tuple], set[tuple[str, str, str]]]:
    """What an ingest can skip: episode_id -> (content_hash, precheck_passed, reasons), and the set of
    (content_hash, embodiment, replay_hash) already scored."""
    con = connect(catalog)
    try:
        eps = {r[0]: (r[1], r[2], tuple(r[3] or ())) for r in
               con.execute("SELECT episode_id, content_hash, precheck_passed, reasons FROM episodes").fetchall()}
        scored = {tuple(r) for r in con.execute("SELECT DISTINCT content_hash, embodiment, replay_hash FROM scores").fetchall()}
    finally:
        con.close()
    return eps, scored


def summary(catalog: Catalog) -> dict[str, Any]:
    """Counts, pre-check reasons, and S / S_cross statistics per score version and embodiment."""
    con = connect(catalog)
    try:
        n, n_pass = con.execute("SELECT count(*), count(*) FILTER (WHERE precheck_passed) FROM episodes").fetchone()
        reasons = Counter()
        for (rs,) in con.execute("SELECT reasons FROM episodes WHERE NOT precheck_passed").fetchall():
            reasons.update(rs or [])
        per = con.execute("""SELECT score_version, embodiment, count(*), avg("S"), median("S"), min("S"), max("S")
                             FROM scores GROUP BY ALL ORDER BY ALL""").fetchall()
        cross = con.execute("""SELECT score_version, count(*), avg(S_cross), median(S_cross) FROM cross_scores
                               GROUP BY ALL ORDER BY ALL""").fetchall()
    finally:
        con.close()
    return {
        "catalog": str(catalog.root), "episodes": int(n), "precheck_passed": int(n_pass or 0), "precheck_failed": int(n - (n_pass or 0)),
        "reasons": dict(reasons.most_common()),
        "scores": [{"score_version": v, "embodiment": e, "n": int(c), "mean_S": m, "median_S": md, "min_S": lo, "max_S": hi}
                   for v, e, c, m, md, lo, hi in per],
        "cross": [{"score_version": v, "n": int(c), "mean_S_cross": m, "median_S_cross": md} for v, c, m, md in cross],
    }
