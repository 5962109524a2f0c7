"""What every on-disk format module provides, and the options readers share."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

from vista_core.episode import Episode, LoadFailure

#: Arm that single-arm data is attributed to when the file does not say (UMI's robot0 = right).
SINGLE_ARM_DEFAULT = "right"

LoadResult = Episode | LoadFailure


class NotRepresentable(ValueError):
    """An episode (usually a deliberately faulty one) that a format cannot store as given."""


@dataclass(frozen=True)
class ReadOptions:
    """Reader settings a user may need to supply.

    fps: sample rate (Hz) for files that store no timestamps and no rate attribute
        (FastUMI HDF5 without ``timestamps``; UMI zarr defaults to 59.94).
    single_arm: arm name for single-arm data whose file does not name the arm.
    hdf5_bgr: FastUMI HDF5 images are BGR (OpenCV-written) unless the file says otherwise.
    task: task text for episodes whose files carry none (UMI zarr, SLAM csv, bare sessions).
    """

    fps: float | None = None
    single_arm: str = SINGLE_ARM_DEFAULT
    hdf5_bgr: bool = True
    task: str = ""


@dataclass(frozen=True)
class FormatSpec:
    """One raw-episode format.

    ``detect(path)`` says whether ``path`` (file or directory) is an instance of the format;
    ``read(path, episode_id, options)`` yields one result per episode and never raises for bad
    input (it yields :class:`LoadFailure` instead). ``carries_gripper`` / ``carries_video`` tell the
    pre-check which streams the format is expected to hold.
    """

    name: str
    is_dir_format: bool
    detect: Callable[[Path], bool]
    read: Callable[[Path, str, ReadOptions], Iterator[LoadResult]]
    carries_gripper: bool = True
    carries_video: bool = True
    extensions: tuple[str, ...] = ()


def failure(episode_id: str, path: Path, fmt: str, code: str, detail: str) -> LoadFailure:
    return LoadFailure(episode_id=episode_id, source=str(path), format=fmt, code=code, detail=detail)


def guarded(fmt: str, path: Path, episode_id: str, gen: Iterator[LoadResult]) -> Iterator[LoadResult]:
    """Turn any exception escaping a reader into one ``unreadable_file`` failure (never crash a batch)."""
    try:
        yield from gen
    except Exception as exc:  # noqa: BLE001 - the point is to contain everything
        yield failure(episode_id, path, fmt, "unreadable_file", f"{type(exc).__name__}: {exc}")
