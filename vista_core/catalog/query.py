"""DuckDB over the catalog: views ``episodes``, ``scores``, ``selections`` (latest row per key) and ``cross_scores``
(S_cross per episode and score version: the mean of S over the embodiments scored)."""

from __future__ import annotations

from collections import Counter
from typing import Any, Callable, TypeVar

from vista_core.catalog.store import Catalog

T = TypeVar("T")


class QueryRefused(ValueError):
    """A statement the read-only query command does not run."""


#: what ``vista catalog query`` runs: reads only
ALLOWED_STATEMENTS = ("SELECT", "EXPLAIN")


def connect(catalog: Catalog, sandbox: bool = False):
    """A DuckDB connection with the catalog's views.

    ``sandbox``: the connection may then read the catalog's parts and nothing else -- no other
    file, no writes (``COPY``), no ``ATTACH``, no extensions, no configuration change
    (``allowed_paths`` = the parts, external access off, configuration locked).
    """
    import duckdb

    con = duckdb.connect()
    if sandbox:  # a remote catalog's parts arrive as Arrow tables: DuckDB then reads no file at all
        local = [] if catalog.remote else catalog.part_files()
        paths = ", ".join("'" + p.as_posix().replace("'", "''") + "'" for p in local)
        con.execute(f"SET allowed_paths = [{paths}]")
        con.execute("SET autoinstall_known_extensions = false")
        con.execute("SET autoload_known_extensions = false")
    catalog.views(con)
    con.execute("""CREATE VIEW cross_scores AS
        SELECT content_hash, score_version, any_value(episode_id) AS episode_id,
               CASE WHEN count("S") = count(*) THEN avg("S") END AS S_cross,
               count(*) AS n_embodiments, list(embodiment ORDER BY embodiment) AS embodiments
        FROM scores GROUP BY content_hash, score_version""")
    if sandbox:
        con.execute("SET enable_external_access = false")
        con.execute("SET lock_configuration = true")
    return con


def query(catalog: Catalog, sql: str):
    """Run a read-only ``sql`` against the views in a sandboxed connection; returns a pyarrow
    Table. Raises :class:`QueryRefused` for any statement but SELECT / EXPLAIN, and DuckDB's own
    permission error for a read outside the catalog."""
    import duckdb

    def go():
        con = connect(catalog, sandbox=True)
        try:
            try:
                statements = con.extract_statements(sql)
            except duckdb.Error as exc:
                raise QueryRefused(f"not valid SQL: {str(exc).splitlines()[0]}") from None
            if len(statements) != 1:
                raise QueryRefused(f"one statement at a time ({len(statements)} given)")
            kind = statements[0].type.name
            if kind not in ALLOWED_STATEMENTS:
                raise QueryRefused(f"{kind} statements are refused: the query command only reads (SELECT)")
            return con.sql(sql).to_arrow_table()
        finally:
            con.close()

    return catalog.run(go)


def using(catalog: Catalog, fn: Callable[[Any], T]) -> T:
    """``fn(connection)`` over the catalog's views, healing: a part that fails to read is
    quarantined and ``fn`` runs again (see :meth:`Catalog.run`)."""

    def go() -> T:
        con = connect(catalog)
        try:
            return fn(con)
        finally:
            con.close()

    return catalog.run(go)


def latest_replays(catalog: Catalog):
    """One score row per replay (content_hash, embodiment, replay_hash): the most recent of any score
    version -- its raw measures are what re-scoring needs. A pyarrow Table in the scores schema."""
    return using(catalog, lambda con: con.sql("""SELECT * EXCLUDE (_r) FROM (SELECT *, row_number() OVER (
        PARTITION BY content_hash, embodiment, replay_hash ORDER BY scored_at DESC) AS _r FROM scores) WHERE _r = 1
        AND error IS NULL""").to_arrow_table())


def known_state(catalog: Catalog) -> dict[str, Any]:
    """What an ingest can skip, per episode id: a :class:`~vista_core.ingest.Known` with the last
    row's content hash, pre-check outcome and reasons, and the (embodiment, replay_hash) pairs
    already scored for that content."""
    from vista_core.ingest import Known

    if not catalog._listing("episodes"):  # a new catalog knows nothing (and needs no DuckDB: ~0.7 s)
        return {}

    def go(con):
        # an episode whose file changed has one row per content it had: the newest row says what it is now
        rows = con.execute("""WITH last AS (SELECT episode_id, content_hash, precheck_passed, reasons FROM (
                                  SELECT *, row_number() OVER (PARTITION BY episode_id ORDER BY ingested_at DESC) AS _r
                                  FROM episodes) WHERE _r = 1)
                              SELECT e.episode_id, e.content_hash, e.precheck_passed, e.reasons,
                                     list(DISTINCT [s.embodiment, s.replay_hash]) FILTER (WHERE s.embodiment IS NOT NULL)
                              FROM last e LEFT JOIN scores s ON s.content_hash = e.content_hash
                              GROUP BY ALL""").fetchall()
        return {eid: Known(h, bool(p), tuple(rs or ()), frozenset(tuple(x) for x in (sc or ()))) for eid, h, p, rs, sc in rows}

    return using(catalog, go)


def summary(catalog: Catalog) -> dict[str, Any]:
    """Counts, pre-check reasons, S / S_cross statistics per score version and embodiment, replays
    that could not run, and quarantined parts."""
    return using(catalog, lambda con: summary_in(con, catalog))


def summary_in(con, catalog: Catalog) -> dict[str, Any]:
    """:func:`summary` on an open connection ``con`` with ``catalog``'s views (one connection for
    several reads: opening one costs ~0.1 s)."""
    n, n_pass = con.execute("SELECT count(*), count(*) FILTER (WHERE precheck_passed) FROM episodes").fetchone()
    reasons: Counter = Counter()
    for (rs,) in con.execute("SELECT reasons FROM episodes WHERE NOT precheck_passed").fetchall():
        reasons.update(rs or [])
    per = con.execute("""SELECT score_version, embodiment, count("S"), avg("S"), median("S"), min("S"), max("S")
                         FROM scores GROUP BY ALL ORDER BY ALL""").fetchall()
    cross = con.execute("""SELECT score_version, count(S_cross), avg(S_cross), median(S_cross) FROM cross_scores
                           GROUP BY ALL ORDER BY ALL""").fetchall()
    errors = con.execute("""SELECT episode_id, embodiment, error FROM scores WHERE error IS NOT NULL
                            ORDER BY 1, 2""").fetchall()
    return {
        "catalog": catalog.uri, "episodes": int(n), "precheck_passed": int(n_pass or 0), "precheck_failed": int(n - (n_pass or 0)),
        "reasons": dict(reasons.most_common()),
        "scores": [{"score_version": v, "embodiment": e, "n": int(c), "mean_S": m, "median_S": md, "min_S": lo, "max_S": hi}
                   for v, e, c, m, md, lo, hi in per],
        "cross": [{"score_version": v, "n": int(c), "mean_S_cross": m, "median_S_cross": md} for v, c, m, md in cross],
        "replay_errors": [{"episode_id": e, "embodiment": b, "error": x} for e, b, x in errors],
        "quarantined": catalog.quarantined(),
    }
