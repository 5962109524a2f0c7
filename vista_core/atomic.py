"""Write-then-rename: a reader sees the old file (or folder) or the new one, never half of one.

Every write goes to a temporary name of its own beside the target --
``.<name>.<host>-<pid>-<random>.tmp`` (``host``: 8 hex digits of the host name's hash), created
exclusively, so two writers of the same target never share one -- is optionally ``fsync`` ed,
and is renamed into place (atomic on POSIX within one filesystem). A write that fails removes its
temporary file; one whose process was killed leaves it, and :func:`sweep_abandoned` removes it
later (its writer is gone from this host, or it has not changed for an hour). Files get the mode
an ordinary ``open`` would give (0666 less the umask), folders 0777 less the umask.

:func:`replacing` and :func:`new_folder` are the two primitives; the ``write_*`` helpers are
built on them.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import socket
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

if TYPE_CHECKING:
    import pyarrow as pa


def _host_tag() -> str:
    return hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


_TEMPORARY = re.compile(r"^\..+\.(?:(?P<host>[0-9a-f]{8})-(?P<pid>\d+)-)?[0-9a-f]{8,12}\.tmp$")


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{_host_tag()}-{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def sweep_abandoned(folder: str | Path, stale_s: float = 3600.0) -> list[Path]:
    """Remove the temporary files and folders in ``folder`` whose writer was killed mid-write:
    written on this host by a process that is gone, or (another host's, or an older name without
    its writer) unchanged for ``stale_s`` seconds. A live writer's temporary is never touched.
    Returns what was removed."""
    folder = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except FileNotFoundError:
        return removed
    host, now = _host_tag(), time.time()
    for entry in entries:
        m = _TEMPORARY.match(entry.name)
        if m is None:
            continue
        try:
            age = now - entry.stat(follow_symlinks=False).st_mtime
        except FileNotFoundError:  # renamed into place meanwhile
            continue
        if m["pid"] is not None and m["host"] == host:
            if _alive(int(m["pid"])):
                continue
        elif age < stale_s:
            continue
        path = Path(entry.path)
        if entry.is_dir(follow_symlinks=False):
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        removed.append(path)
    return removed


@contextmanager
def replacing(path: str | Path, fsync: bool = False) -> Iterator[Path]:
    """A new, empty temporary file beside ``path`` to write; when the block ends without an error
    it replaces ``path``, else it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(path)
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def new_folder(path: str | Path) -> Iterator[Path]:
    """A new temporary folder beside ``path`` to fill; when the block ends without an error it is
    renamed to ``path`` (which must not exist: FileExistsError), else it is removed."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(path)
    os.mkdir(tmp, 0o777)
    try:
        yield tmp
        if path.exists():
            raise FileExistsError(f"{path} exists")
        os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_bytes(path: str | Path, data: bytes, fsync: bool = False) -> Path:
    with replacing(path, fsync) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | Path, text: str, fsync: bool = False) -> Path:
    return write_bytes(path, text.encode("utf-8"), fsync)


def write_json(path: str | Path, obj: Any, fsync: bool = False, **dumps: Any) -> Path:
    """``obj`` as JSON (default: indent 1, sorted keys, ``str`` for what JSON lacks)."""
    return write_text(path, json.dumps(obj, **{"indent": 1, "sort_keys": True, "default": str, **dumps}), fsync)


def write_parquet(path: str | Path, table: "pa.Table", compression: str | None = "zstd", fsync: bool = False,
                  row_group_size: int | None = None) -> Path:
    import pyarrow.parquet as pq

    kw: dict[str, Any] = {"row_group_size": row_group_size} if row_group_size else {}
    if compression is not None:
        kw["compression"] = compression
    with replacing(path, fsync) as tmp:
        pq.write_table(table, tmp, **kw)
    return Path(path)
