"""Object storage: ``s3://bucket/prefix`` URIs for sources and catalogs, through pyarrow's S3 client.

So that workers on different machines need no shared file system, a source or a catalog may be
an ``s3://`` URI. Where the S3 service is and who we are come from the standard AWS settings:

- ``AWS_ENDPOINT_URL_S3`` or ``AWS_ENDPOINT_URL`` (e.g. ``http://127.0.0.1:9000`` for MinIO or a
  local test server; unset = AWS itself), ``AWS_REGION`` / ``AWS_DEFAULT_REGION`` (default
  ``us-east-1``);
- credentials from the AWS chain (``AWS_ACCESS_KEY_ID`` / ``AWS_SECRET_ACCESS_KEY``, a profile,
  an instance role).

Object stores have no rename, so writers here never rely on one: a part is one PUT of a uniquely
named object (visible whole or not at all; S3 reads are strongly consistent after a write).
"""

from __future__ import annotations

import hashlib
import os
import shutil
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlparse

from vista_core import atomic

if TYPE_CHECKING:
    import pyarrow.fs as pafs

SCHEMES = ("s3://",)


def pyarrow_fs():
    """pyarrow's file systems, imported on first use (75 ms a local run need not pay)."""
    import pyarrow.fs

    return pyarrow.fs


def is_remote(uri: str | Path) -> bool:
    """Whether ``uri`` names object storage rather than a local path."""
    return isinstance(uri, str) and uri.startswith(SCHEMES)


class ObjectStoreError(RuntimeError):
    """Object storage could not be reached or used (endpoint, credentials, bucket)."""


@lru_cache(maxsize=8)
def _s3(endpoint: str | None, region: str) -> pafs.S3FileSystem:
    kw: dict = {"region": region}
    if endpoint:
        u = urlparse(endpoint if "://" in endpoint else f"https://{endpoint}")
        kw.update(endpoint_override=u.netloc, scheme=u.scheme or "https")
    return pyarrow_fs().S3FileSystem(**kw)


def s3_filesystem() -> pafs.S3FileSystem:
    """The S3 client the environment describes (see the module docstring)."""
    endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL") or None
    region = os.environ.get("AWS_REGION") or os.environ.get("AWS_DEFAULT_REGION") or "us-east-1"
    return _s3(endpoint, region)


@dataclass(frozen=True)
class Location:
    """A folder or file on object storage: ``uri`` (``s3://bucket/key``) and its pyarrow path."""

    uri: str

    @property
    def path(self) -> str:
        return self.uri[len("s3://"):].rstrip("/")

    @property
    def fs(self) -> pafs.S3FileSystem:
        return s3_filesystem()

    @property
    def name(self) -> str:
        return self.path.rsplit("/", 1)[-1]

    def child(self, *names: str) -> "Location":
        return Location("s3://" + "/".join([self.path, *names]))

    def info(self) -> pafs.FileInfo:
        return _call(self, lambda: self.fs.get_file_info(self.path))

    def exists(self) -> bool:
        return self.info().type != pyarrow_fs().FileType.NotFound

    def is_dir(self) -> bool:
        return self.info().type == pyarrow_fs().FileType.Directory

    def files(self, recursive: bool = True) -> list[pafs.FileInfo]:
        """The objects under this prefix (none when it does not exist), sorted by path."""
        sel = pyarrow_fs().FileSelector(self.path, recursive=recursive, allow_not_found=True)
        return sorted((i for i in _call(self, lambda: self.fs.get_file_info(sel)) if i.type == pyarrow_fs().FileType.File),
                      key=lambda i: i.path)

    def read_bytes(self) -> bytes:
        def go() -> bytes:
            with self.fs.open_input_stream(self.path) as fh:
                return fh.read()
        return _call(self, go)

    def write_bytes(self, data: bytes) -> None:
        """One PUT: the object appears whole or not at all."""
        def go() -> None:
            with self.fs.open_output_stream(self.path) as fh:
                fh.write(data)
        _call(self, go)

    def delete(self) -> None:
        try:
            self.fs.delete_file(self.path)
        except FileNotFoundError:
            pass

    def copy_to(self, other: "Location") -> None:
        _call(self, lambda: self.fs.copy_file(self.path, other.path))


def _call(loc: Location, fn):
    try:
        return fn()
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise ObjectStoreError(f"{loc.uri}: {str(exc).splitlines()[0]}") from None


def cache_root() -> Path:
    """Where remote objects are staged on this machine (``VISTA_CACHE``, default ~/.cache/vista)."""
    return Path(os.environ.get("VISTA_CACHE") or Path.home() / ".cache" / "vista")


def mirror(src: Location, dest: Path, *, skip_suffixes: tuple[str, ...] = ()) -> Path:
    """Make ``dest`` hold what ``src`` holds (a folder prefix, or one object), downloading only the
    objects whose size or modification time changed; files under ``dest`` that a prefix ``src`` no
    longer holds are removed. Objects whose name ends in one of ``skip_suffixes`` are stood in for by an
    empty file (listing needs to know a video exists, not to read it). Returns ``dest`` -- for one
    object, the file's path inside it."""
    info = src.info()
    if info.type == pyarrow_fs().FileType.NotFound:
        raise FileNotFoundError(f"{src.uri}: no such object or prefix")
    single = info.type == pyarrow_fs().FileType.File
    objects = [info] if single else src.files()
    base = src.path.rsplit("/", 1)[0] if single else src.path
    dest.mkdir(parents=True, exist_ok=True)
    keep: set[Path] = set()
    for obj in objects:
        rel = obj.path[len(base):].lstrip("/")
        local = dest / rel
        keep.add(local)
        stub = rel.lower().endswith(skip_suffixes)
        stamp = local.with_name(f".{local.name}.stamp")
        want = f"{obj.size} {obj.mtime_ns} {'stub' if stub else 'full'}"
        if local.exists() and stamp.exists() and stamp.read_text() == want:
            continue
        local.parent.mkdir(parents=True, exist_ok=True)
        with atomic.replacing(local) as tmp:
            if not stub:
                _call(src, lambda: _download(obj.path, tmp))
        atomic.write_text(stamp, want)
    for p in ([] if single else sorted(dest.rglob("*"), reverse=True)):  # what the prefix no longer holds
        if p.is_file() and not p.name.startswith(".") and p not in keep:
            p.unlink()
            p.with_name(f".{p.name}.stamp").unlink(missing_ok=True)
    return dest / src.name if single else dest


def _download(path: str, to: Path) -> None:
    with s3_filesystem().open_input_stream(path) as fh, open(to, "wb") as out:
        shutil.copyfileobj(fh, out, 1 << 20)


def stage_dir(uri: str, purpose: str) -> Path:
    """A per-URI folder under the cache for ``purpose`` (``listing``, ``episodes``, ...)."""
    return cache_root() / purpose / hashlib.sha256(uri.encode()).hexdigest()[:16]
