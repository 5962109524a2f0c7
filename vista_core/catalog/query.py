"""DuckDB over the catalog: views ``episodes``, ``scores``, ``selections`` (latest row per key) and ``cross_scores``
(S_cross per episode and score version: the mean of S over the embodiments scored)."""

from __future__ import annotations

import math
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, TypeVar

from vista_core.catalog.store import Catalog

T = TypeVar("T")


class QueryRefused(ValueError):
    """A statement the read-only query command does not run."""


#: what ``vista catalog query`` runs: reads only
ALLOWED_STATEMENTS = ("SELECT", "EXPLAIN")


@dataclass(frozen=True)
class QueryLimits:
    """Bounds on one ``vista catalog query``: wall time (s), DuckDB's memory (bytes; it never
    spills to disk), rows returned. A query past one is stopped with :class:`QueryStopped`."""

    timeout_s: float = 60.0
    memory_bytes: int = 2 << 30
    max_rows: int = 10_000

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"timeout must be a positive number of seconds, got {self.timeout_s!r}")
        if not (isinstance(self.memory_bytes, int) and self.memory_bytes >= 16 << 20):
            raise ValueError(f"memory limit must be at least 16 MB, got {self.memory_bytes!r}")
        if not (isinstance(self.max_rows, int) and self.max_rows >= 1):
            raise ValueError(f"max rows must be a positive integer, got {self.max_rows!r}")


class QueryStopped(RuntimeError):
    """A query stopped at one of its :class:`QueryLimits` (the text says which)."""


def connect(catalog: Catalog, sandbox: bool = False, limits: QueryLimits | None = None):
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
        if limits is not None:
            con.execute(f"SET memory_limit = '{int(limits.memory_bytes)}B'")
            con.execute("SET max_temp_directory_size = '0B'")  # no spilling: the memory limit is the bound
            con.execute("SET preserve_insertion_order = false")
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


def query(catalog: Catalog, sql: str, limits: QueryLimits | None = None):
    """:func:`run_query`'s table; more rows than ``limits.max_rows`` is :class:`QueryStopped`
    (a caller never gets a silently shortened answer)."""
    limits = limits or QueryLimits()
    table, truncated = run_query(catalog, sql, limits)
    if truncated:
        raise QueryStopped(f"more than {limits.max_rows} rows (the row limit)")
    return table


def run_query(catalog: Catalog, sql: str, limits: QueryLimits | None = None):
    """Run a read-only ``sql`` against the views in a sandboxed connection; returns ``(table,
    truncated)``: a pyarrow Table of at most ``limits.max_rows`` rows, and whether more rows were
    there. Raises :class:`QueryRefused` for any statement but SELECT / EXPLAIN, DuckDB's own
    permission error for a read outside the catalog, and :class:`QueryStopped` at the time or
    memory limit."""
    import duckdb
    import pyarrow as pa

    limits = limits or QueryLimits()

    def go():
        con = connect(catalog, sandbox=True, limits=limits)
        timer = threading.Timer(limits.timeout_s, con.interrupt)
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
            timer.start()
            try:
                reader = con.sql(sql).to_arrow_reader(min(limits.max_rows + 1, 65_536))
                batches, n = [], 0
                for batch in reader:
                    batches.append(batch)
                    n += batch.num_rows
                    if n > limits.max_rows:
                        break
                table = pa.Table.from_batches(batches, schema=reader.schema)
            except duckdb.InterruptException:
                raise QueryStopped(f"stopped after {limits.timeout_s:g} s (the time limit; --timeout)") from None
            except duckdb.OutOfMemoryException:
                raise QueryStopped(f"stopped at {limits.memory_bytes / 2**20:.0f} MiB (the memory limit; --memory)") from None
            return table.slice(0, limits.max_rows), n > limits.max_rows
        finally:
            timer.cancel()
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


@dataclass
class Known:
    """What the catalog already holds for one episode id: its last row's key facts and the replays
    done for that content (``(embodiment, replay_hash)``). Small, so it travels with a batch."""

    content_hash: str | None
    precheck_passed: bool
    reasons: tuple[str, ...]
    scored: frozenset[tuple[str, str]] = field(default_factory=frozenset)


def failed_episodes(catalog: Catalog) -> list[tuple[str, list[str], list[str]]]:
    """(episode_id, reasons, details) of every episode that failed its pre-check, by id."""
    return using(catalog, lambda con: con.execute(
        "SELECT episode_id, reasons, details FROM episodes WHERE NOT precheck_passed ORDER BY 1").fetchall())


def scores_by_episode(catalog: Catalog, score_version: str) -> list[tuple[str, float, list[str], list[float | None], float | None]]:
    """Per episode of ``score_version``, by id: (episode_id, s_tc, embodiments by name, their S in
    the same order, the mean S)."""
    return using(catalog, lambda con: con.execute("""
        SELECT s.episode_id, any_value(s.s_tc), list(s.embodiment ORDER BY s.embodiment), list(s."S" ORDER BY s.embodiment),
               avg(s."S") FROM scores s WHERE s.score_version = ? GROUP BY 1 ORDER BY 1""", [score_version]).fetchall())


def worst_replays(catalog: Catalog, score_version: str, n: int, embodiment: str | None = None) -> list[dict[str, Any]]:
    """The ``n`` lowest-S replays of ``score_version`` (on ``embodiment`` only, if given), lowest
    first: episode_id, embodiment, S, the episode's source, format and read_options, and the
    placement (placement_offset_m m, robot frame; placement_yaw_deg) it was scored at."""
    where = "AND s.embodiment = ?" if embodiment else ""
    table = using(catalog, lambda con: con.execute(f"""
        SELECT s.episode_id, s.embodiment, s."S", e.source, e.format, e.read_options, s.placement_offset_m, s.placement_yaw_deg
        FROM scores s JOIN (SELECT DISTINCT ON (content_hash) * FROM episodes) e USING (content_hash)
        WHERE s.score_version = ? AND s."S" IS NOT NULL {where} ORDER BY s."S", s.episode_id, s.embodiment LIMIT ?""",
        [score_version, *([embodiment] if embodiment else []), n]).to_arrow_table())
    return table.to_pylist()


def known_state(catalog: Catalog) -> dict[str, Any]:
    """What an ingest can skip, per episode id: a :class:`Known` with the last
    row's content hash, pre-check outcome and reasons, and the (embodiment, replay_hash) pairs
    already scored for that content."""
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
