"""Raw episode formats: detection, discovery and reading into canonical episodes.

``read_source(path)`` walks a file or folder, auto-detects every supported format (or forces one
with ``format=``) and yields one :class:`~vista_core.episode.Episode` or
:class:`~vista_core.episode.LoadFailure` per episode, lazily: nothing is read before it is yielded
and a broken file never stops the walk.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Iterator

from vista_core.formats import fastumi_hdf5, fastumi_session, lerobot, slam_csv, umi_zarr
from vista_core.episode import LoadFailure
from vista_core.formats.base import FormatSpec, LoadResult, NotRepresentable, ReadOptions, guarded, printable, source_of, special_file_problem

# detection order matters for directories: a LeRobot dataset or a session folder is a leaf
FORMATS: dict[str, FormatSpec] = {
    spec.name: spec
    for spec in (lerobot.FORMAT, fastumi_session.FORMAT, umi_zarr.FORMAT, fastumi_hdf5.FORMAT, slam_csv.FORMAT)
}

__all__ = ["FORMATS", "FormatSpec", "LoadResult", "NothingRecognised", "NotRepresentable", "ReadOptions", "check_recognised",
           "detect_format", "discover", "read_source"]


class UnknownFormatError(ValueError):
    """A ``--format`` name that no reader has."""


class NothingRecognised(ValueError):
    """A file or folder, named explicitly, in which no reader recognises anything."""


#: what each reader recognises, for messages
RECOGNISES = {
    "lerobot": "a folder with meta/info.json",
    "fastumi_session": "a session folder with left*/ right*/ Merged_Trajectory",
    "umi_zarr": "*.zarr.zip",
    "fastumi_hdf5": "*.hdf5 / *.h5",
    "slam_csv": "*camera_trajectory.csv or a UMI demos/demo_*/ folder",
}


def supported_formats() -> str:
    return "; ".join(f"{name} ({RECOGNISES.get(name, '')})" for name in FORMATS)


def check_recognised(source: str | Path, format: str | None = None) -> None:
    """Raise :class:`NothingRecognised` when ``source`` holds nothing any reader (or ``format``) takes."""
    source = Path(source)
    if next(iter(discover(source, format)), None) is None:
        what = "file" if source.is_file() else "folder"
        raise NothingRecognised(f"no supported episode format in {what} {source}"
                                + (f" read as {format}" if format else "")
                                + f" (supported: {supported_formats()}; force a reader with --format)")


def detect_format(path: Path) -> str | None:
    """Name of the format ``path`` is, or None."""
    for spec in FORMATS.values():
        try:
            if spec.detect(path):
                return spec.name
        except OSError:
            continue
    return None


def _matches_extension(spec: FormatSpec, path: Path) -> bool:
    name = path.name.lower()
    return any(name.endswith(ext) for ext in spec.extensions)


def discover(root: Path, format: str | None = None) -> Iterator[tuple[Path, str]]:
    """Yield ``(path, format)`` for every episode container under ``root`` (sorted, recursive).

    A detected directory (LeRobot dataset, session folder, zarr dir) is not descended into.
    With ``format``, only items of that format are yielded; a file format also takes files by
    extension, and ``root`` itself is read as that format when nothing else matched.
    """
    root = Path(root)
    if format is not None and format not in FORMATS:
        raise UnknownFormatError(f"unknown format '{format}'; known: {', '.join(FORMATS)}")
    if root.is_file():
        fmt = format or detect_format(root)
        if fmt:
            yield root, fmt
        return
    found = False
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        here = Path(dirpath)
        fmt = detect_format(here)
        if fmt and (format is None or fmt == format):
            found = True
            dirnames[:] = []
            yield here, fmt
            continue
        keep = []
        for d in dirnames:
            sub = here / d
            sub_fmt = detect_format(sub)
            if sub_fmt and (format is None or sub_fmt == format):
                found = True
                yield sub, sub_fmt
            elif not d.startswith("."):
                keep.append(d)
        dirnames[:] = keep
        for name in sorted(filenames):
            p = here / name
            if special_file_problem(p):  # named like an episode file but none (a FIFO, a device, a broken link): reported
                fmt = next((f for f, spec in FORMATS.items() if (format is None or f == format) and _matches_extension(spec, p)), None)
            else:
                fmt = detect_format(p)
            if format is not None and fmt != format:
                fmt = format if (fmt is None and _matches_extension(FORMATS[format], p)) else None
            if fmt:
                found = True
                yield p, fmt
    if format is not None and not found and FORMATS[format].is_dir_format:
        yield root, format


def episode_id_for(path: Path, root: Path) -> str:
    """Stable id: the container's path relative to the scanned root (its name when it is the root)."""
    try:
        if special_file_problem(Path(path)):  # a loop or a dangling link: its own name in its (resolved) folder
            full = Path(path).parent.resolve() / Path(path).name
        else:
            full = Path(path).resolve()
        rel = full.relative_to(Path(root).resolve())
    except ValueError:
        rel = Path(Path(path).name)
    return printable(rel.as_posix() if str(rel) != "." else Path(path).resolve().name)


def read_source(source: str | Path, format: str | None = None, options: ReadOptions | None = None) -> Iterator[LoadResult]:
    """Every episode under ``source`` (file or folder), as Episode or LoadFailure, lazily."""
    source = Path(source)
    if not source.exists():
        raise FileNotFoundError(f"no such file or folder: {source}")
    opts = options or ReadOptions()
    base = source if source.is_dir() else source.parent
    for path, fmt in discover(source, format):
        eid = episode_id_for(path, base)
        stored = source_of(path)
        for item in guarded(fmt, path, eid, FORMATS[fmt].read(path, eid, opts)):
            if stored != str(path) and item.source == str(path):  # a name that is not UTF-8: its reversible form
                item = dataclasses.replace(item, source=stored) if isinstance(item, LoadFailure) else _with_source(item, stored)
            yield item


def _with_source(ep, source: str):
    ep.source = source
    return ep
