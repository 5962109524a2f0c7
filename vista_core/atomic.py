"""Write-then-rename file writes: a reader sees the old file or the new one, never half of one.

Each writes ``.<name>.tmp`` beside the target, optionally ``fsync`` s it, and ``os.replace`` s it
into place (atomic on POSIX within one filesystem).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq


def _tmp(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.name}.tmp")


def _finish(tmp: Path, path: Path, fsync: bool) -> Path:
    if fsync:
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def write_bytes(path: str | Path, data: bytes, fsync: bool = False) -> Path:
    path = Path(path)
    tmp = _tmp(path)
    tmp.write_bytes(data)
    return _finish(tmp, path, fsync)


def write_text(path: str | Path, text: str, fsync: bool = False) -> Path:
    return write_bytes(path, text.encode("utf-8"), fsync)


def write_json(path: str | Path, obj: Any, fsync: bool = False) -> Path:
    return write_text(path, json.dumps(obj, indent=1, sort_keys=True, default=str), fsync)


def write_parquet(path: str | Path, table: pa.Table, compression: str | None = "zstd", fsync: bool = False,
                  row_group_size: int | None = None) -> Path:
    path = Path(path)
    tmp = _tmp(path)
    kw = {"row_group_size": row_group_size} if row_group_size else {}
    if compression is None:
        pq.write_table(table, tmp, **kw)
    else:
        pq.write_table(table, tmp, compression=compression, **kw)
    return _finish(tmp, path, fsync)
