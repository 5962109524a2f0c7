"""Sources on object storage: list from a light mirror, read from a staged copy.

The readers read local files (h5py, zarr, PyAV), so a source at an ``s3://`` URI is read through
this machine's cache (:func:`vista_core.objectstore.cache_root`):

- **Listing** mirrors the source prefix with every video stood in for by an empty file (detection
  and episode indexes never decode video), then lists it as a local folder; each container's
  path is mapped back to its URI, so an :class:`~vista_core.formats.refs.EpisodeRef` names the
  object store and any worker on any machine can read it. Episode ids are the same as for a local
  copy of the source (paths relative to the source).
- **Reading** stages one container at a time: the object (HDF5, zarr.zip), its folder (LeRobot
  dataset, FastUMI Pro session), or for a SLAM csv the files beside it (its video). Mirrors are
  incremental: an object whose size and modification time are unchanged is not downloaded again.
  Each process stages into a folder of its own (``episodes/<pid>/``): two workers reading
  episodes of one container at once never see each other's half-written or removed copy.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from vista_core import objectstore
from vista_core.formats import FORMATS
from vista_core.objectstore import Location

#: never opened to detect or index a container; stood in for by empty files when listing
MEDIA_SUFFIXES = (".mp4", ".mov", ".mkv", ".avi", ".webm", ".h264", ".jpg", ".jpeg", ".png", ".jxl")


def listing_mirror(source: str) -> tuple[Path, Path]:
    """Mirror ``source`` for listing; returns (the local source -- folder or file --, the folder
    its paths are relative to)."""
    loc = Location(source.rstrip("/"))
    if not loc.exists():
        raise FileNotFoundError(f"no such object or prefix: {source}")
    dest = objectstore.stage_dir(loc.uri, "listing")
    if loc.is_dir():
        local = objectstore.mirror(loc, dest / loc.name, skip_suffixes=MEDIA_SUFFIXES)
        return local, local
    local = objectstore.mirror(loc, dest, skip_suffixes=MEDIA_SUFFIXES)
    return local, dest


def remote_container(local: Path, mirror_base: Path, source: str, single: bool) -> str:
    """The URI of a container found at ``local`` in the listing mirror rooted at ``mirror_base``
    (``single``: the source is one object, which is then the container). No request is made."""
    loc = Location(source.rstrip("/"))
    rel = Path(local).relative_to(mirror_base).as_posix()
    if single:
        return loc.uri
    return loc.uri if rel == "." else loc.child(*rel.split("/")).uri


def stage(container: str, fmt: str) -> Path:
    """A local copy of the remote ``container`` that format ``fmt``'s reader can open; its path."""
    loc = Location(container.rstrip("/"))
    dest = _episode_dir(loc.uri)
    if FORMATS[fmt].is_dir_format:
        return objectstore.mirror(loc, dest / loc.name)
    if fmt == "slam_csv":  # camera_trajectory.csv reads the demo's video beside it
        parent = Location(loc.uri.rsplit("/", 1)[0])
        folder = dest / parent.name
        folder.mkdir(parents=True, exist_ok=True)
        for obj in parent.files(recursive=False):
            objectstore.mirror(Location("s3://" + obj.path), folder)
        return folder / loc.name
    return objectstore.mirror(loc, dest)


def unstage(container: str) -> None:
    """Remove the staged copy of ``container`` (the next read stages it again)."""
    shutil.rmtree(_episode_dir(Location(container.rstrip("/")).uri), ignore_errors=True)


def _episode_dir(uri: str) -> Path:
    """This process's staging folder for ``uri`` (per process: concurrent readers stay apart)."""
    return objectstore.stage_dir(uri, f"episodes/{os.getpid()}")
