"""Catalog storage: append-only Parquet parts, written atomically, read through DuckDB.

Layout::

    CATALOG/catalog.json            {"schema_version": 3}
    CATALOG/episodes/part-*.parquet
    CATALOG/scores/part-*.parquet
    CATALOG/selections/part-*.parquet
    CATALOG/quarantine/<table>/part-*.parquet (+ .reason.txt)   parts that could not be read
    CATALOG/.lock                   held by the run writing the catalog (JSON: pid, host, since)

A part is written to a hidden temporary file and renamed into place, so a crash never leaves a
half-written part visible; a batch either appears whole or not at all, and a re-run redoes only
the missing batches. Reads collapse rows that share a natural key (:data:`schema.KEYS`) to the
latest one, so re-running is idempotent even if a batch was written twice.

Object storage: ``root`` may be an ``s3://bucket/prefix`` URI (:mod:`vista_core.objectstore`).
The layout is the same; a part is then one PUT of a uniquely named object (no rename needed), a
quarantined part is copied aside and deleted, parts are read with pyarrow and queried as Arrow
tables, and the lock is an object written and read back (see :meth:`Catalog.lock`).

Healing: every part is checked (Parquet footer and schema) before it is read; one that fails --
truncated, corrupt, or with columns that are not the table's -- is moved to ``quarantine/`` with
its reason, and what it held is simply missing, so the next ingest scores it again. Good rows are
never touched. Writing: :meth:`Catalog.append` takes rows with exactly the table's keys and finite
numbers only (no NaN is ever stored); :meth:`Catalog.lock` serialises writers.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import pyarrow as pa

from vista_core import atomic, objectstore
from vista_core.clock import utcnow
from vista_core.objectstore import Location
from vista_core.catalog.schema import KEYS, READABLE_VERSIONS, SCHEMA_VERSION, TABLES

#: a local catalog's disk must have this much free before a command writes to it
MIN_FREE_BYTES = 16 << 20


class CatalogError(RuntimeError):
    pass


class CatalogLocked(CatalogError):
    """Another live run holds the catalog's write lock."""


class Catalog:
    """The scored catalog in a local folder or at an ``s3://`` URI.

    ``uri``: where it is, as given (for messages); ``root``: a local folder -- the catalog itself,
    or, for a remote catalog, this machine's working folder for what is written beside it (reports).
    """

    def __init__(self, root: str | Path, create: bool = True):
        self.remote = objectstore.is_remote(root)
        self.loc = Location(str(root).rstrip("/")) if self.remote else None
        self.uri = self.loc.uri if self.loc else str(Path(root))
        self.root = objectstore.stage_dir(self.uri, "catalogs") if self.remote else Path(root)
        self._checked: dict[tuple[str, int, int], frozenset[str] | None] = {}  # part -> its columns (None: bad)
        text = self._read_text("catalog.json")
        if text is not None:
            try:
                version = json.loads(text).get("schema_version")
            except ValueError as exc:
                raise CatalogError(f"{self.uri}: unreadable catalog.json ({exc})") from None
            if version not in READABLE_VERSIONS:
                raise CatalogError(f"{self.uri}: catalog schema {version}, this version reads {list(READABLE_VERSIONS)}")
            self.version = int(version)
        elif create:
            self._write_bytes("catalog.json", json.dumps({"schema_version": SCHEMA_VERSION}).encode())
            self.version = SCHEMA_VERSION
        else:
            raise CatalogError(f"no catalog at {self.uri}")

    def __str__(self) -> str:
        return self.uri

    # ------------------------------------------------------------------------------ files

    def _read_text(self, rel: str) -> str | None:
        """A small file of the catalog (None when absent)."""
        try:
            if self.loc:
                return self.loc.child(*rel.split("/")).read_bytes().decode()
            return (self.root / rel).read_text()
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise CatalogError(f"{self.uri}: cannot read {rel} ({exc})") from None

    def _write_bytes(self, rel: str, data: bytes) -> None:
        if self.loc:
            self.loc.child(*rel.split("/")).write_bytes(data)
        else:
            atomic.write_bytes(self.root / rel, data)

    def check_writable(self, tables: Iterable[str] = ()) -> None:
        """Refuse, before any work, a catalog this process cannot write: a file is created and
        removed in the catalog's folder and in each of ``tables``' (a real write: permission bits
        say nothing for root, a read-only mount or an immutable folder). Raises CatalogError."""
        import tempfile

        for rel in ["", *tables]:
            if self.loc:
                probe = self.loc.child(*[p for p in rel.split("/") if p], f".write-probe-{os.getpid()}")
                try:
                    probe.write_bytes(b"")
                    probe.delete()
                except Exception as exc:  # noqa: BLE001 - the store's errors vary by backend
                    raise CatalogError(f"catalog {self.uri} is not writable ({type(exc).__name__}: {exc})") from None
                continue
            folder = self.root / rel
            try:
                folder.mkdir(parents=True, exist_ok=True)
                fd, name = tempfile.mkstemp(prefix=".write-probe-", dir=folder)
                os.close(fd)
                os.unlink(name)
            except OSError as exc:
                raise CatalogError(f"catalog {self.uri} is not writable ({folder}: {exc.strerror or exc})") from None
            try:
                free = shutil.disk_usage(folder).free
            except OSError:
                continue
            if free < MIN_FREE_BYTES:
                raise CatalogError(f"catalog {self.uri}: only {free / 2**20:.1f} MiB free on its disk "
                                   f"(at least {MIN_FREE_BYTES / 2**20:.0f} MiB needed)")

    def put_file(self, local: Path, rel: str) -> str:
        """Copy a file written on this machine into the catalog (``reports/x.html``); its URI.
        For a local catalog whose ``root`` already holds it, nothing moves."""
        if self.loc:
            self.loc.child(*rel.split("/")).write_bytes(Path(local).read_bytes())
            return self.loc.child(*rel.split("/")).uri
        dest = self.root / rel
        if Path(local).resolve() != dest.resolve():
            atomic.write_bytes(dest, Path(local).read_bytes())
        return str(dest)

    # ------------------------------------------------------------------------------ parts

    def parts(self, table: str) -> list[Path | str]:
        """The table's readable parts (sorted; local paths, or ``s3://`` URIs for a remote catalog);
        unreadable ones are quarantined on the way."""
        return [p for p, _ in self._parts(table)]

    def _listing(self, table: str) -> list[tuple[Path | str, str, int, int]]:
        """(part, name, size, mtime_ns) of every part file of ``table``."""
        out = []
        if self.loc:
            for i in self.loc.child(table).files(recursive=False):
                name = i.path.rsplit("/", 1)[-1]
                if name.startswith("part-") and name.endswith(".parquet"):
                    out.append(("s3://" + i.path, name, int(i.size), int(i.mtime_ns or 0)))
            return out
        for p in sorted((self.root / table).glob("part-*.parquet")):
            try:
                st = p.stat()
            except FileNotFoundError:  # quarantined or replaced by another process meanwhile
                continue
            out.append((p, p.name, st.st_size, st.st_mtime_ns))
        return out

    def _parts(self, table: str) -> list[tuple[Path | str, frozenset[str]]]:
        out = []
        for p, name, size, mtime in self._listing(table):
            key = (name, size, mtime)
            if key not in self._checked:
                problem, cols = _part_problem(p, table)
                if problem:
                    self.quarantine(table, p, problem)
                self._checked[key] = None if problem else cols
            cols = self._checked[key]
            if cols is not None:
                out.append((p, cols))
        return out

    def quarantine(self, table: str, part: Path | str, reason: str) -> Path | str | None:
        """Move an unreadable part aside with its reason; its rows will be produced again."""
        stamp = f"{utcnow().isoformat()} {reason}\n".encode()
        if self.loc:
            src = Location(str(part))
            dest = self.loc.child("quarantine", table, src.name)
            try:
                src.copy_to(dest)
            except FileNotFoundError:
                return None
            Location(dest.uri + ".reason.txt").write_bytes(stamp)
            src.delete()
            return dest.uri
        part = Path(part)
        dest = self.root / "quarantine" / table / part.name
        dest.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.replace(part, dest)
        except FileNotFoundError:
            return None
        atomic.write_bytes(dest.with_name(dest.name + ".reason.txt"), stamp)
        return dest

    def quarantined(self) -> list[dict[str, str]]:
        """Quarantined parts: table, file, reason."""
        out = []
        if self.loc:
            for i in self.loc.child("quarantine").files():
                if i.path.endswith(".parquet"):
                    why = self._read_text(i.path[len(self.loc.path) + 1:] + ".reason.txt")
                    out.append({"table": i.path.rsplit("/", 2)[-2], "part": i.path.rsplit("/", 1)[-1],
                                "reason": why.strip() if why else "unknown"})
            return out
        for p in sorted((self.root / "quarantine").glob("*/part-*.parquet")):
            why = p.with_name(p.name + ".reason.txt")
            out.append({"table": p.parent.name, "part": p.name,
                        "reason": why.read_text().strip() if why.exists() else "unknown"})
        return out

    def append(self, table: str, rows: "Iterable[dict[str, Any]] | pa.Table", run_id: str) -> Path | str | None:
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
            rows = [{k: _utf8(v) for k, v in r.items()} for r in rows]
            try:
                data = pa.Table.from_pylist(rows, schema=schema)
            except (pa.ArrowException, TypeError, ValueError) as exc:
                raise CatalogError(f"{table}: a value does not fit the schema: {exc}") from None
        if data.num_rows == 0:
            return None
        _refuse_non_finite(table, data)
        if self.version < SCHEMA_VERSION:  # parts of this version follow: older code must not read them
            self._write_bytes("catalog.json", json.dumps({"schema_version": SCHEMA_VERSION}).encode())
            self.version = SCHEMA_VERSION
        name = f"part-{utcnow().strftime('%Y%m%dT%H%M%S%f')}-{run_id[:8]}-{uuid.uuid4().hex[:8]}.parquet"
        if self.loc:  # one PUT of a uniquely named object: whole or absent, no rename needed
            import pyarrow.parquet as pq

            buf = pa.BufferOutputStream()
            pq.write_table(data, buf, compression=None)
            dest = self.loc.child(table, name)
            dest.write_bytes(buf.getvalue().to_pybytes())
            return dest.uri
        folder = self.root / table
        folder.mkdir(parents=True, exist_ok=True)
        return atomic.write_parquet(folder / name, data, compression=None, fsync=True)

    # ------------------------------------------------------------------------------ reads

    def sql_source(self, table: str, con: Any = None) -> str:
        """A DuckDB relation of the table with one row per natural key (the latest written).
        Parts written by older schema versions read with their missing columns as NULL. A local
        catalog's parts are read by DuckDB itself; a remote one's are read here with pyarrow and
        registered on ``con`` (required then) as the Arrow table ``_parts_<table>``."""
        parts = self._parts(table)
        if not parts:
            cols = ", ".join(f"NULL::{_duck_type(f.type)} AS \"{f.name}\"" for f in TABLES[table])
            return f"(SELECT {cols} WHERE false)"
        if self.loc:
            if con is None:
                raise CatalogError("a remote catalog's relations need the DuckDB connection to register them on")
            data = self._read_remote(table, parts)
            if data is None:
                return self.sql_source(table, con)
            con.register(f"_parts_{table}", data)
            scan = f"_parts_{table}"
        else:
            files = ", ".join("'" + p.as_posix().replace("'", "''") + "'" for p, _ in parts)
            scan = f"read_parquet([{files}], filename=true, union_by_name=true)"
        keys = ", ".join(f'"{k}"' for k in KEYS[table])
        stamp = {"episodes": "ingested_at", "scores": "scored_at", "selections": "selected_at"}[table]
        present = frozenset().union(*(c for _, c in parts))
        cols = ", ".join(f'"{f.name}"' if f.name in present else f'NULL::{_duck_type(f.type)} AS "{f.name}"'
                         for f in TABLES[table])
        return (f"(SELECT {cols} FROM (SELECT *, row_number() OVER (PARTITION BY {keys} "
                f"ORDER BY \"{stamp}\" DESC, filename DESC) AS _rank FROM {scan}) WHERE _rank = 1)")

    def _read_remote(self, table: str, parts: list[tuple[Any, frozenset[str]]]) -> pa.Table | None:
        """Every remote part of ``table`` as one Arrow table with a ``filename`` column; None when a
        part failed to read (it is quarantined; the caller lists the parts again)."""
        import pyarrow.parquet as pq

        tables = []
        for uri, _ in parts:
            loc = Location(str(uri))
            try:
                t = pq.read_table(pa.BufferReader(loc.read_bytes()))
            except FileNotFoundError:
                continue  # quarantined by another reader meanwhile
            except Exception as exc:  # noqa: BLE001 - any failure to read the part is its reason
                self.quarantine(table, uri, f"could not be read: {type(exc).__name__}: {str(exc)[:200]}")
                self._checked.clear()
                return None
            tables.append(t.append_column("filename", pa.array([loc.uri] * t.num_rows, pa.string())))
        if not tables:
            return TABLES[table].empty_table().append_column("filename", pa.array([], pa.string()))
        return pa.concat_tables(tables, promote_options="permissive")

    def views(self, con: Any) -> None:
        """Create the views ``episodes``, ``scores`` and ``selections`` on DuckDB connection ``con``."""
        for table in TABLES:
            con.execute(f"CREATE VIEW {table} AS SELECT * FROM {self.sql_source(table, con)}")

    def part_files(self) -> list[Path | str]:
        """Every readable part of every table (what a sandboxed query may read)."""
        return [p for t in TABLES for p in self.parts(t)]

    def run(self, fn: Callable[[], Any]) -> Any:
        """Run a read ``fn`` that scans parts; a part DuckDB cannot read is quarantined and ``fn``
        runs again (never more often than there are parts)."""
        left = None  # tries left: the parts there are at the first failure (not listed on the way to a success)
        while True:
            try:
                return fn()
            except Exception as exc:  # noqa: BLE001 - inspected below, re-raised if not a bad part
                bad = None if self.loc else _failing_part(exc, self.root)
                if bad is None:
                    raise
                left = len(self.part_files()) if left is None else left - 1
                if left <= 0:
                    raise CatalogError(f"{self.uri}: parts keep failing to read") from exc
                table = bad.parent.name
                self.quarantine(table, bad, f"DuckDB could not read it: {str(exc).splitlines()[0][:300]}")

    def read(self, table: str) -> pa.Table:
        import duckdb

        def go() -> pa.Table:
            if not self.parts(table):
                return TABLES[table].empty_table()
            con = duckdb.connect()
            try:
                return con.sql(f"SELECT * FROM {self.sql_source(table, con)}").to_arrow_table().cast(TABLES[table])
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
        :class:`CatalogLocked`. Once held, the temporary files a killed writer left in a local
        catalog are removed (:func:`vista_core.atomic.sweep_abandoned`; never a live writer's).
        """
        lock = _RemoteLock(self.loc.child(".lock")) if self.loc else _LocalLock(self.root / ".lock")
        me = {"owner": owner, "pid": os.getpid(), "host": socket.gethostname(), "since": utcnow().isoformat(),
              "token": uuid.uuid4().hex}
        deadline = time.monotonic() + max(0.0, wait_s)
        told = False
        while True:
            if lock.create(me):
                break
            holder = lock.read()
            if holder is None or _stale(lock, holder, stale_s):
                _break_lock(lock, holder)
                continue
            if time.monotonic() >= deadline:
                raise CatalogLocked(f"catalog {self.uri} is being written by {holder.get('owner', '?')} "
                                    f"(pid {holder.get('pid')} on {holder.get('host')}, since {holder.get('since')})")
            if on_wait and not told:
                on_wait(holder)
                told = True
            time.sleep(0.5)
        if not self.loc:
            for folder in (self.root, *(self.root / t for t in TABLES), *(self.root / "quarantine" / t for t in TABLES)):
                atomic.sweep_abandoned(folder)
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(min(5.0, stale_s / 4)):
                try:
                    if (lock.read() or {}).get("token") == me["token"]:
                        lock.touch(me)
                except OSError:
                    pass

        t = threading.Thread(target=beat, name="catalog-lock-heartbeat", daemon=True)
        t.start()
        try:
            yield
        finally:
            stop.set()
            t.join(timeout=1)
            if (lock.read() or {}).get("token") == me["token"]:
                lock.unlink()


class _LocalLock:
    """``CATALOG/.lock`` on a local file system: created with O_EXCL, heartbeat = its mtime."""

    def __init__(self, path: Path):
        self.path = path

    def create(self, me: dict[str, Any]) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "w") as fh:
            json.dump(me, fh)
        return True

    def read(self) -> dict[str, Any] | None:
        """The holder ({} when there is no lock; None for a half-written or garbage lock)."""
        try:
            return json.loads(self.path.read_text())
        except FileNotFoundError:
            return {}
        except (ValueError, OSError):
            return None

    def age(self) -> float | None:
        try:
            return time.time() - self.path.stat().st_mtime
        except FileNotFoundError:
            return None

    def touch(self, me: dict[str, Any]) -> None:
        os.utime(self.path)

    def unlink(self) -> None:
        self.path.unlink(missing_ok=True)


class _RemoteLock:
    """``CATALOG/.lock`` on object storage, which has no exclusive create: the lock is written
    only when absent, then read back after a settling pause, and held only if it still carries our
    token (S3 reads are strongly consistent after a write, so of two runs that raced, the later
    writer wins and the other sees it). Two runs could still both pass if one's write stalled past
    the pause; that would duplicate work, never corrupt the catalog (unique part names, newest row
    per key). The heartbeat rewrites the object (its age is its Last-Modified)."""

    SETTLE_S = 1.0

    def __init__(self, loc: Location):
        self.loc = loc

    def create(self, me: dict[str, Any]) -> bool:
        if self.loc.exists():
            return False
        self.loc.write_bytes(json.dumps(me).encode())
        time.sleep(self.SETTLE_S)
        return (self.read() or {}).get("token") == me["token"]

    def read(self) -> dict[str, Any] | None:
        try:
            return json.loads(self.loc.read_bytes())
        except FileNotFoundError:
            return {}
        except ValueError:
            return None

    def age(self) -> float | None:
        info = self.loc.info()
        if info.type == objectstore.pyarrow_fs().FileType.NotFound or info.mtime_ns is None:
            return None
        return time.time() - info.mtime_ns / 1e9

    def touch(self, me: dict[str, Any]) -> None:
        self.loc.write_bytes(json.dumps(me).encode())

    def unlink(self) -> None:
        self.loc.delete()


# ---------------------------------------------------------------------------------- helpers


def _part_problem(path: Path | str, table: str) -> tuple[str | None, frozenset[str]]:
    """Why a part cannot be part of ``table`` (None when its footer and columns are fine), and its
    columns (a part written by an older schema lacks the newer ones)."""
    import pyarrow.parquet as pq

    try:
        if objectstore.is_remote(path):
            loc = Location(str(path))
            with loc.fs.open_input_file(loc.path) as fh:
                schema = pq.read_metadata(fh).schema.to_arrow_schema()
        else:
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


def _utf8(v: Any) -> Any:
    """A string value that Parquet can store: a lone surrogate (a file name's undecodable byte
    carried into a message or a task) becomes ``\\xNN``; other values as they are."""
    if isinstance(v, str):
        try:
            v.encode("utf-8")
        except UnicodeEncodeError:
            return v.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace") if _escapable(v) \
                else v.encode("utf-8", "backslashreplace").decode("utf-8")
        return v
    if isinstance(v, list):
        return [_utf8(x) for x in v]
    return v


def _escapable(v: str) -> bool:
    try:
        v.encode("utf-8", "surrogateescape")
        return True
    except UnicodeEncodeError:
        return False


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


def _stale(lock: "_LocalLock | _RemoteLock", holder: dict[str, Any], stale_s: float) -> bool:
    if not holder:
        return False  # vanished meanwhile: the create is retried
    age = lock.age()
    if age is None:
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


def _break_lock(lock: "_LocalLock | _RemoteLock", holder: dict[str, Any] | None) -> None:
    """Remove a stale lock (only if it is still the one judged stale)."""
    if holder == {}:
        return
    if holder is None and (lock.age() or 0.0) < 5:
        time.sleep(0.2)  # a lock being written right now
        return
    if holder is not None and lock.read() != holder:
        return
    lock.unlink()
