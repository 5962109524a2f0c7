"""What every on-disk format module provides, and the options readers share."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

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
    hdf5_bgr: color order of FastUMI HDF5 pixel arrays when the file has no ``color_order``
        attribute; None = by layout (BGR under ``robot_*``/the root, as FastUMI's OpenCV recorders
        write; RGB under ``left_hand``/``right_hand``, as that converter stores them).
    task: task text for episodes whose files carry none (UMI zarr, SLAM csv, bare sessions).
    state_layout: how a LeRobot ``observation.state`` vector is laid out (see
        :data:`vista_core.formats.lerobot.STATE_LAYOUTS`); None = from the feature names, else
        from the width.
    max_samples: most pose samples one episode may declare; a file declaring more is
        ``unreadable_file`` before anything is allocated (1,000,000 = 4.6 h at 60 Hz).
    """

    fps: float | None = None
    single_arm: str = SINGLE_ARM_DEFAULT
    hdf5_bgr: bool | None = None
    task: str = ""
    state_layout: str | None = None
    max_samples: int = 1_000_000

    def __post_init__(self) -> None:
        if self.fps is not None:
            check_fps(self.fps, "fps")
        if self.single_arm not in ("left", "right"):
            raise ValueError(f"single_arm must be 'left' or 'right', got {self.single_arm!r}")
        if not (isinstance(self.max_samples, int) and self.max_samples > 0):
            raise ValueError(f"max_samples must be a positive integer, got {self.max_samples!r}")


#: the frame rates an episode may declare (Hz): a rate outside is a broken file, not a recording
FPS_RANGE = (0.1, 10_000.0)


def check_fps(value: object, what: str) -> float:
    """``value`` as a rate in :data:`FPS_RANGE` (Hz), else ValueError naming ``what``. Only a number
    is a rate: a string (``"30"``) or a boolean (``true``) in a file is refused, not read as one."""
    import numbers

    lo, hi = FPS_RANGE
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{what} must be a number of frames per second, got {type(value).__name__} {value!r}")
    fps = float(value)
    if not math.isfinite(fps) or not lo <= fps <= hi:
        raise ValueError(f"{what} must be between {lo:g} and {hi:g} frames per second, got {value!r}")
    return fps


@dataclass(frozen=True)
class FormatSpec:
    """One raw-episode format.

    ``detect(path)`` says whether ``path`` (file or directory) is an instance of the format;
    ``read(path, episode_id, options)`` yields one result per episode and never raises for bad
    input (it yields :class:`LoadFailure` instead). ``carries_gripper`` / ``carries_video`` say
    which streams the format holds (readers put them on each episode as ``expects``).
    """

    name: str
    is_dir_format: bool
    detect: Callable[[Path], bool]
    read: Callable[[Path, str, ReadOptions], Iterator[LoadResult]]
    carries_gripper: bool = True
    carries_video: bool = True
    extensions: tuple[str, ...] = ()
    #: ``list_ids(path, container_id, options)``: the container's episode ids from its index alone
    #: (no arrays); None = one episode per container, under the container's id
    list_ids: Callable[[Path, str, ReadOptions], Iterator[str]] | None = None


def failure(episode_id: str, path: Path, fmt: str, code: str, detail: str) -> LoadFailure:
    return LoadFailure(episode_id=episode_id, source=source_of(path), format=fmt, code=code, detail=printable(detail))


#: a source path whose name is not UTF-8 is stored as this prefix + its bytes percent-encoded
FS_BYTES = "fsbytes:"


def source_of(path: Path | str) -> str:
    """A source path as the catalog stores it: the path itself, or -- when its name is not valid
    UTF-8 (Linux names are bytes) -- ``fsbytes:`` and the name's bytes percent-encoded, which
    :func:`path_of` turns back into the same file."""
    text = str(path)
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        from urllib.parse import quote_from_bytes

        return FS_BYTES + quote_from_bytes(os.fsencode(text), safe="/")


def path_of(source: str) -> Path:
    """The file a :func:`source_of` string names."""
    if source.startswith(FS_BYTES):
        from urllib.parse import unquote_to_bytes

        return Path(os.fsdecode(unquote_to_bytes(source[len(FS_BYTES):])))
    return Path(source)


def printable(name: str) -> str:
    """A name for ids and messages: itself when valid UTF-8, else its undecodable bytes as ``\\xNN``."""
    try:
        name.encode("utf-8")
        return name
    except UnicodeEncodeError:
        return os.fsencode(name).decode("utf-8", "backslashreplace")


def special_file_problem(path: Path) -> str | None:
    """Why ``path`` cannot be read as an episode file without opening it (a FIFO would block, a
    device never ends): a dangling symlink, a symlink loop, a FIFO, a device, a socket. None for a
    regular file or a folder."""
    import errno
    import os
    import stat

    try:
        st = os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "a symlink loop"
        if os.path.islink(path):
            return f"a dangling symlink (to {os.readlink(path)})"
        return f"cannot stat it: {exc.strerror}"
    if stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode):
        return None
    kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a character device" if stat.S_ISCHR(st.st_mode)
            else "a block device" if stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "a special file")
    return kind + (f" (through the symlink to {os.readlink(path)})" if os.path.islink(path) else "")


def guarded(fmt: str, path: Path, episode_id: str, gen: Iterator[LoadResult]) -> Iterator[LoadResult]:
    """Turn any exception escaping a reader into one ``unreadable_file`` failure (never crash a
    batch); a path that is no regular file or folder is refused before the reader opens it."""
    problem = special_file_problem(path)
    if problem:
        gen.close()
        yield failure(episode_id, path, fmt, "unreadable_file", f"{path.name} is not a regular file: it is {problem}")
        return
    try:
        yield from gen
    except Exception as exc:  # noqa: BLE001 - the point is to contain everything
        yield failure(episode_id, path, fmt, "unreadable_file", f"{type(exc).__name__}: {exc}")


class RowBuffer:
    """Numeric rows collected into one float64 array, converted in blocks so a long text file costs
    about 8 bytes per value, not a Python list's 30+; refuses more than ``max_rows`` rows."""

    def __init__(self, ncols: int, max_rows: int, what: str, block: int = 8192):
        self.ncols, self.max_rows, self.what, self.block = ncols, max_rows, what, block
        self._blocks: list["np.ndarray"] = []
        self._rows: list[list[float]] = []
        self.n = 0

    def add(self, row: list[float]) -> None:
        if self.n >= self.max_rows:
            raise ValueError(f"{self.what}: more than {self.max_rows} rows, the most samples an episode may have")
        self._rows.append(row)
        self.n += 1
        if len(self._rows) >= self.block:
            self._flush()

    def _flush(self) -> None:
        import numpy as np

        if self._rows:
            self._blocks.append(np.asarray(self._rows, dtype=np.float64).reshape(-1, self.ncols))
            self._rows = []

    def array(self) -> "np.ndarray":
        import numpy as np

        self._flush()
        return np.concatenate(self._blocks) if self._blocks else np.zeros((0, self.ncols))
