"""Catalog storage: append-only Parquet parts, written atomically, read through DuckDB.

Layout::

    CATALOG/catalog.json            {"schema_version": 2}
    CATALOG/episodes/part-*.parquet
    CATALOG/scores/part-*.parquet
    CATALOG/selections/part-*.parquet
    CATALOG/quarantine/<table>/part-*.parquet (+ .reason.txt)   parts that could not be read
    CATALOG/.lock                   held by the run writing the catalog (JSON: pid, host, since)

A part is written to a hidden temporary file and renamed into place, so a crash never leaves a
half-written part visible; a batch either appears whole or not at all, and a re-run redoes only
the missing batches. Reads collapse rows that share a natural key (:data:`schema.KEYS`) to the
latest one, so re-running is idempotent even if a batch was written twice.

Healing: every part is checked (Parquet footer and schema) before it is read; one that fails --
truncated, corrupt, or with columns that are not the table's -- is moved to ``quarantine/`` with
its reason, and what it held is simply missing, so the next ingest scores it again. Good rows are
never touched. Writing: :meth:`Catalog.append` takes rows with exactly the table's keys and finite
numbers only (no NaN is ever stored); :meth:`Catalog.lock` serialises writers.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
import uuid
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import pyarrow as pa

from vista_core import atomic
from vista_core.catalog.schema import KEYS, READABLE_VERSIONS, SCHEMA_VERSION, TABLES


class CatalogError(RuntimeError):
    pass


class CatalogLocked(CatalogError):
    """Another live run holds the catalog's write lock."""


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Catalog:
    def __init__(self, root: str | Path, create: bool = True):
        self.root = Path(root)
        self._checked: dict[tuple[str, int, int], frozenset[str] | None] = {}  # part -> its columns (None: bad)
        meta = self.root / "catalog.json"
        if meta.exists():
            try:
                version = json.loads(meta.read_text()).get("schema_version")
            except (ValueError, OSError) as exc:
                raise CatalogError(f"{self.root}: unreadable catalog.json ({exc})") from None
            if version not in READABLE_VERSIONS:
                raise CatalogError(f"{self.root}: catalog schema {version}, this version reads {list(READABLE_VERSIONS)}")
            self.version = int(version)
        elif create:
            self.root.mkdir(parents=True, exist_ok=True)
            atomic.write_bytes(meta, json.dumps({"schema_version": SCHEMA_VERSION}).encode())
            self.version = SCHEMA_VERSION
        else:
            raise CatalogError(f"no catalog at {self.root}")

    # ------------------------------------------------------------------------------ parts

    def parts(self, table: str) -> list[Path]:
        """The table's readable parts (sorted); unreadable ones are quarantined on the way."""
        return [p for p, _ in self._parts(table)]

    def _parts(self, table: str) -> list[tuple[Path, frozenset[str]]]:
        out = []
        for p in sorted((self.root / table).glob("part-*.parquet")):
            try:
                st = p.stat()
            except FileNotFoundError:  # quarantined or replaced by another process meanwhile
                continue
            key = (p.name, st.st_size, st.st_mtime_ns)
            if key not in self._checked:
                problem, cols = _part_problem(p, table)
                if problem:
                    self.quarantine(table, p, problem)
                self._checked[key] = None if problem else cols
            cols = self._checked[key]
            if cols is not None:
                out.append((p, cols))
        return out

    def quarantine(self, table: str, part: Path, reason: str) -> Path | None:
        """Move an unreadable part aside with its reason; its rows will be produced again."""
        dest = self.root / "quarantine" / table / part.name
        dest.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.replace(part, dest)
        except FileNotFoundError:
            return None
        atomic.write_text(dest.with_name(dest.name + ".reason.txt"), f"{utcnow().isoformat()} {reason}\n")
        return dest

    def quarantined(self) -> list[dict[str, str]]:
        """Quarantined parts: table, file, reason."""
        out = []
        for p in sorted((self.root / "quarantine").glob("*/part-*.parquet")):
            why = p.with_name(p.name + ".reason.txt")
            out.append({"table": p.parent.name, "part": p.name,
                        "reason": why.read_text().strip() if why.exists() else "unknown"})
        return out

    def append(self, table: str, rows: "Iterable[dict[str, Any]] | pa.Table", run_id: str) -> Path | None:
        """Write ``rows`` (dicts with exactly the table's keys, or an Arrow table) as one new part,
        atomically; returns its path, or None for no rows. Raises CatalogError for a row with a
        missing or unknown key, a value of the wrong type, or a non-finite number."""
        schema = TABLES[table]
        if isinstance(rows, pa.Table):
            missing = [n for n in schema.names if n not in rows.column_names]
            if missing:
                raise CatalogError(f"{table}: rows lack {missing}")
            data = rows.select(schema.names).cast(schema)
        else:
            rows = list(rows)
            want = set(schema.names)
            for i, r in enumerate(rows):
                keys = set(r)
                if keys != want:
                    raise CatalogError(f"{table} row {i}: missing keys {sorted(want - keys)}, unknown keys {sorted(keys - want)}")
            try:
                data = pa.Table.from_pylist(rows, schema=schema)
            except (pa.ArrowException, TypeError, ValueError) as exc:
                raise CatalogError(f"{table}: a value does not fit the schema: {exc}") from None
        if data.num_rows == 0:
            return None
        _refuse_non_finite(table, data)
        if self.version < SCHEMA_VERSION:  # parts of this version follow: older code must not read them
            atomic.write_bytes(self.root / "catalog.json", json.dumps({"schema_version": SCHEMA_VERSION}).encode())
            self.version = SCHEMA_VERSION
        folder = self.root / table
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"part-{utcnow().strftime('%Y%m%dT%H%M%S%f')}-{run_id[:8]}-{uuid.uuid4().hex[:8]}.parquet"
        return atomic.write_parquet(path, data, compression=None, fsync=True)

    # ------------------------------------------------------------------------------ reads

    def sql_source(self, table: str) -> str:
        """A DuckDB relation of the table with one row per natural key (the latest written).
        Parts written by older schema versions read with their missing columns as NULL."""
        parts = self._parts(table)
        if not parts:
            cols = ", ".join(f"NULL::{_duck_type(f.type)} AS \"{f.name}\"" for f in TABLES[table])
            return f"(SELECT {cols} WHERE false)"
        files = ", ".join("'" + p.as_posix().replace("'", "''") + "'" for p, _ in parts)
        keys = ", ".join(f'"{k}"' for k in KEYS[table])
        stamp = {"episodes": "ingested_at", "scores": "scored_at", "selections": "selected_at"}[table]
        present = frozenset().union(*(c for _, c in parts))
        cols = ", ".join(f'"{f.name}"' if f.name in present else f'NULL::{_duck_type(f.type)} AS "{f.name}"'
                         for f in TABLES[table])
        return (f"(SELECT {cols} FROM (SELECT *, row_number() OVER (PARTITION BY {keys} "
                f"ORDER BY \"{stamp}\" DESC, filename DESC) AS _rank FROM read_parquet([{files}], filename=true, "
                f"union_by_name=true)) WHERE _rank = 1)")

    def part_files(self) -> list[Path]:
        """Every readable part of every table (what a sandboxed query may read)."""
        return [p for t in TABLES for p in self.parts(t)]

    def run(self, fn: Callable[[], Any]) -> Any:
        """Run a read ``fn`` that scans parts; a part DuckDB cannot read is quarantined and ``fn``
        runs again (never more often than there are parts)."""
        for _ in range(len(self.part_files()) + 1):
            try:
                return fn()
            except Exception as exc:  # noqa: BLE001 - inspected below, re-raised if not a bad part
                bad = _failing_part(exc, self.root)
                if bad is None:
                    raise
                table = bad.parent.name
                self.quarantine(table, bad, f"DuckDB could not read it: {str(exc).splitlines()[0][:300]}")
        raise CatalogError(f"{self.root}: parts keep failing to read")

    def read(self, table: str) -> pa.Table:
        import duckdb

        def go() -> pa.Table:
            if not self.parts(table):
                return TABLES[table].empty_table()
            con = duckdb.connect()
            try:
                return con.sql(f"SELECT * FROM {self.sql_source(table)}").to_arrow_table().cast(TABLES[table])
            finally:
                con.close()

        return self.run(go)

    # ------------------------------------------------------------------------------ writers

    @contextmanager
    def lock(self, owner: str, *, wait_s: float = 0.0, stale_s: float = 60.0,
             on_wait: Callable[[dict[str, Any]], None] | None = None) -> Iterator[None]:
        """Hold the catalog's write lock while the body runs (one writing run at a time).

        The lock is ``CATALOG/.lock``, created exclusively, holding the owner, pid, host and a
        heartbeat refreshed every few seconds. A lock is stale -- and taken over -- when its process
        is gone (same host) or its heartbeat is older than ``stale_s``. A live lock makes this wait
        up to ``wait_s`` seconds (``on_wait`` is told once who holds it), then raise
        :class:`CatalogLocked`.
        """
        path = self.root / ".lock"
        me = {"owner": owner, "pid": os.getpid(), "host": socket.gethostname(), "since": utcnow().isoformat(),
              "token": uuid.uuid4().hex}
        deadline = time.monotonic() + max(0.0, wait_s)
        told = False
        while True:
            if _try_create(path, me):
                break
            holder = _read_lock(path)
            if holder is None or _stale(path, holder, stale_s):
                _break_lock(path, holder)
                continue
            if time.monotonic() >= deadline:
                raise CatalogLocked(f"catalog {self.root} is being written by {holder.get('owner', '?')} "
                                    f"(pid {holder.get('pid')} on {holder.get('host')}, since {holder.get('since')})")
            if on_wait and not told:
                on_wait(holder)
                told = True
            time.sleep(0.5)
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(min(5.0, stale_s / 4)):
                try:
                    if (_read_lock(path) or {}).get("token") == me["token"]:
                        os.utime(path)
                except OSError:
                    pass

        t = threading.Thread(target=beat, name="catalog-lock-heartbeat", daemon=True)
        t.start()
        try:
            yield
        finally:
            stop.set()
            t.join(timeout=1)
            if (_read_lock(path) or {}).get("token") == me["token"]:
                try:
                    path.unlink()
                except FileNotFoundError:
                    pass


# ---------------------------------------------------------------------------------- helpers


def _part_problem(path: Path, table: str) -> tuple[str | None, frozenset[str]]:
    """Why a part cannot be part of ``table`` (None when its footer and columns are fine), and its
    columns (a part written by an older schema lacks the newer ones)."""
    import pyarrow.parquet as pq

    try:
        schema = pq.read_metadata(path).schema.to_arrow_schema()
    except Exception as exc:  # noqa: BLE001 - any failure to read the footer is the reason
        return f"unreadable Parquet footer: {type(exc).__name__}: {str(exc)[:200]}", frozenset()
    want = {f.name: f.type for f in TABLES[table]}
    unknown = [n for n in schema.names if n not in want]
    if unknown:
        return f"columns that are not the {table} table's: {unknown[:5]}", frozenset()
    for key in KEYS[table]:
        if key not in schema.names:
            return f"no key column {key!r}", frozenset()
    for f in schema:
        if not (f.type.equals(want[f.name]) or (pa.types.is_timestamp(f.type) and pa.types.is_timestamp(want[f.name]))):
            return f"column {f.name!r} is {f.type}, the table's is {want[f.name]}", frozenset()
    return None, frozenset(schema.names)


def _failing_part(exc: Exception, root: Path) -> Path | None:
    """The part file an error message names, if it is one of ``root``'s parts."""
    text = str(exc)
    for table in TABLES:
        folder = (root / table).as_posix()
        i = text.find(folder + "/part-")
        if i >= 0:
            end = text.find(".parquet", i)
            if end > 0:
                p = Path(text[i:end + len(".parquet")])
                if p.exists():
                    return p
    return None


def _refuse_non_finite(table: str, data: pa.Table) -> None:
    import numpy as np
    import pyarrow.compute as pc

    for f in data.schema:
        col = data.column(f.name)
        if pa.types.is_floating(f.type):
            vals = col.to_numpy(zero_copy_only=False)
            bad = ~np.isfinite(vals.astype(np.float64)) & ~np.asarray(col.is_null().to_numpy(zero_copy_only=False))
        elif pa.types.is_list(f.type) and pa.types.is_floating(f.type.value_type):
            flat = pc.list_flatten(col).to_numpy(zero_copy_only=False)
            bad = ~np.isfinite(flat.astype(np.float64)) if flat.size else np.zeros(0, bool)
        else:
            continue
        if bad.any():
            raise CatalogError(f"{table}: column {f.name!r} holds {int(bad.sum())} non-finite value(s); "
                               f"the catalog stores numbers or null, never NaN/Inf")


def _duck_type(t: pa.DataType) -> str:
    if pa.types.is_list(t):
        return _duck_type(t.value_type) + "[]"
    return {"string": "VARCHAR", "int64": "BIGINT", "double": "DOUBLE", "bool": "BOOLEAN"}.get(str(t), "TIMESTAMPTZ")


def _try_create(path: Path, me: dict[str, Any]) -> bool:
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as fh:
        json.dump(me, fh)
    return True


def _read_lock(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (ValueError, OSError):
        return None  # half-written or garbage: judged by age in _stale


def _stale(path: Path, holder: dict[str, Any], stale_s: float) -> bool:
    if not holder:
        return False  # vanished meanwhile: the create is retried
    try:
        age = time.time() - path.stat().st_mtime
    except FileNotFoundError:
        return False
    if holder.get("host") == socket.gethostname():
        pid = int(holder.get("pid", -1))
        if pid <= 0 or not _alive(pid):
            return True
    return age > stale_s


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _break_lock(path: Path, holder: dict[str, Any] | None) -> None:
    """Remove a stale lock (only if it is still the one judged stale)."""
    if holder == {}:
        return
    try:
        if holder is None and time.time() - path.stat().st_mtime < 5:
            time.sleep(0.2)  # a lock being written right now
            return
        if holder is not None and _read_lock(path) != holder:
            return
        path.unlink()
    except FileNotFoundError:
        pass

