"""Catalog storage: append-only Parquet parts, written atomically, read through DuckDB.

Layout::

    CATALOG/catalog.json            {"schema_version": 1}
    CATALOG/episodes/part-*.parquet
    CATALOG/scores/part-*.parquet

A part is written to a hidden temporary file and renamed into place, so a crash never leaves a
half-written part visible; a batch either appears whole or not at all, and a re-run redoes only
the missing batches. Reads collapse rows that share a natural key (:data:`schema.KEYS`) to the
latest one, so re-running is idempotent even if a batch was written twice.
"""

from __future__ import annotations

import json
import uuid
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable

import pyarrow as pa

from vista_core import atomic
from vista_core.catalog.schema import KEYS, SCHEMA_VERSION, TABLES


class CatalogError(RuntimeError):
    pass


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Catalog:
    def __init__(self, root: str | Path, create: bool = True):
        self.root = Path(root)
        meta = self.root / "catalog.json"
        if meta.exists():
            version = json.loads(meta.read_text()).get("schema_version")
            if version != SCHEMA_VERSION:
                raise CatalogError(f"{self.root}: catalog schema {version}, this version reads {SCHEMA_VERSION}")
        elif create:
            self.root.mkdir(parents=True, exist_ok=True)
            atomic.write_bytes(meta, json.dumps({"schema_version": SCHEMA_VERSION}).encode())
        else:
            raise CatalogError(f"no catalog at {self.root}")

    def parts(self, table: str) -> list[Path]:
        return sorted((self.root / table).glob("part-*.parquet"))

    def append(self, table: str, rows: "Iterable[dict[str, Any]] | pa.Table", run_id: str) -> Path | None:
        """Write ``rows`` (dicts or an Arrow table) as one new part, atomically; returns its path, or
        None for no rows."""
        schema = TABLES[table]
        if isinstance(rows, pa.Table):
            data = rows.select(schema.names).cast(schema)
        else:
            rows = list(rows)
            data = pa.Table.from_pylist([{k: r.get(k) for k in schema.names} for r in rows], schema=schema)
        if data.num_rows == 0:
            return None
        folder = self.root / table
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"part-{utcnow().strftime('%Y%m%dT%H%M%S%f')}-{run_id[:8]}-{uuid.uuid4().hex[:8]}.parquet"
        return atomic.write_parquet(path, data, compression=None, fsync=True)

    def sql_source(self, table: str) -> str:
        """A DuckDB relation of the table with one row per natural key (the latest written)."""
        parts = self.parts(table)
        if not parts:
            cols = ", ".join(f"NULL::{_duck_type(f.type)} AS \"{f.name}\"" for f in TABLES[table])
            return f"(SELECT {cols} WHERE false)"
        files = ", ".join(f"'{p.as_posix()}'" for p in parts)
        keys = ", ".join(f'"{k}"' for k in KEYS[table])
        stamp = {"episodes": "ingested_at", "scores": "scored_at", "selections": "selected_at"}[table]
        return (f"(SELECT * EXCLUDE (_rank, filename) FROM (SELECT *, row_number() OVER (PARTITION BY {keys} "
                f"ORDER BY \"{stamp}\" DESC, filename DESC) AS _rank FROM read_parquet([{files}], filename=true)) "
                f"WHERE _rank = 1)")

    def read(self, table: str) -> pa.Table:
        import duckdb

        if not self.parts(table):
            return TABLES[table].empty_table()
        con = duckdb.connect()
        try:
            return con.sql(f"SELECT * FROM {self.sql_source(table)}").to_arrow_table()
        finally:
            con.close()


def _duck_type(t: pa.DataType) -> str:
    if pa.types.is_list(t):
        return _duck_type(t.value_type) + "[]"
    return {"string": "VARCHAR", "int64": "BIGINT", "double": "DOUBLE", "bool": "BOOLEAN"}.get(str(t), "TIMESTAMPTZ")

