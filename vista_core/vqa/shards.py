"""UMI-VQA Parquet shards and their manifest.

Layout of a built dataset::

    OUT/manifest.json                   counts per subset and per drop reason, shard list, config
    OUT/shard-00000-of-00003.parquet    one row per QA pair (schema :data:`SHARD_SCHEMA`)

Rows of one image are adjacent (so zstd compresses the repeated image bytes); a shard is closed
once its rows' payload reaches ``max_shard_bytes``. Every file is written under a temporary name
and renamed into place; the manifest is written last, and shards of an earlier build that the new
manifest does not list are removed afterwards, so readers that follow the manifest never see a
mix of two builds.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable

import pyarrow as pa
import pyarrow.parquet as pq

from vista_core import atomic

SHARD_SCHEMA = pa.schema([
    ("qa_id", pa.string()),
    ("image_id", pa.string()),
    ("image", pa.binary()),
    ("image_format", pa.string()),
    ("width", pa.int32()),
    ("height", pa.int32()),
    ("question", pa.string()),
    ("answer", pa.string()),
    ("subset", pa.string()),
    ("episode_id", pa.string()),
    ("frame_index", pa.int64()),
    ("t_ns", pa.int64()),
    ("view", pa.string()),
    ("source", pa.string()),
    ("annotator", pa.string()),
    ("model", pa.string()),
    ("prompt_version", pa.string()),
    ("coords", pa.string()),
    ("converted", pa.bool_()),
])


ROW_GROUP_ROWS = 256  # rows per Parquet row group: what a streaming reader holds at a time (a few MB)


def write_shards(rows: Iterable[dict[str, Any]], out: str | Path, max_shard_bytes: int = 64 << 20) -> list[dict[str, Any]]:
    """Write ``rows`` (already grouped by image) into size-bounded shards of row groups of
    ``ROW_GROUP_ROWS`` rows; returns ``[{"path", "rows", "bytes"}]`` with paths relative to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    groups: list[list[dict[str, Any]]] = [[]]
    size = 0
    for r in rows:
        payload = len(r["image"]) + len(r["question"]) + len(r["answer"])
        if groups[-1] and size + payload > max_shard_bytes:
            groups.append([])
            size = 0
        groups[-1].append(r)
        size += payload
    if groups == [[]]:
        groups = []
    n = max(1, len(groups))
    written = []
    for k, g in enumerate(groups or [[]]):
        name = f"shard-{k:05d}-of-{n:05d}.parquet"
        table = pa.Table.from_pylist(g, schema=SHARD_SCHEMA)
        atomic.write_parquet(out / name, table, row_group_size=ROW_GROUP_ROWS)
        written.append({"path": name, "rows": len(g), "bytes": (out / name).stat().st_size})
    return written


def write_manifest(out: str | Path, manifest: dict[str, Any]) -> Path:
    """Write ``manifest.json`` atomically, then delete shards it does not list."""
    out = Path(out)
    path = out / "manifest.json"
    atomic.write_text(path, json.dumps(manifest, indent=2, sort_keys=True))
    keep = {s["path"] for s in manifest.get("shard_details", [])}
    for old in out.glob("shard-*.parquet"):
        if old.name not in keep:
            old.unlink()
    return path


def read_shards(out: str | Path) -> pa.Table:
    """All rows of a built dataset, following its manifest."""
    out = Path(out)
    manifest = json.loads((out / "manifest.json").read_text())
    tables = [pq.read_table(out / s["path"]) for s in manifest["shard_details"]]
    return pa.concat_tables(tables) if tables else SHARD_SCHEMA.empty_table()
