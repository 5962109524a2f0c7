"""The canonical episode record every reader produces and every later stage consumes.

Units and frames
----------------
- Time: ``int64`` nanoseconds on the recording's own clock (origin arbitrary, usually the first
  sample). Strictly increasing in a valid episode -- readers keep what the file says and the
  pre-check decides, so a broken file can still be represented and diagnosed.
- Position: metres, end-effector (TCP) position in the source's tracking world frame.
- Orientation: quaternion ``[x, y, z, w]`` (scalar last, see :mod:`vista_core.rotations`),
  rotation of the TCP frame in the tracking world frame. Kept as recorded (not normalized);
  the pre-check gates on ``| |q| - 1 |``.
- Gripper: opening width in metres, or normalized to [0, 1] when ``gripper_normalized``.
- Images: ``uint8`` RGB ``(H, W, 3)``, decoded only when asked (:class:`FrameSource`).

Arms are named ``"left"`` and ``"right"``; single-arm data has one arm.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any, Protocol, Sequence, runtime_checkable

import numpy as np
from numpy.typing import NDArray

ARM_NAMES = ("left", "right")
NS_PER_S = 1_000_000_000


def seconds_to_ns(t_s: Any) -> NDArray[np.int64]:
    """Seconds (float) -> int64 nanoseconds, rounded to the nearest nanosecond."""
    return np.round(np.asarray(t_s, dtype=np.float64) * NS_PER_S).astype(np.int64)


def uniform_timestamps_ns(n: int, fps: float, start_ns: int = 0) -> NDArray[np.int64]:
    """``n`` timestamps at a fixed rate ``fps`` (Hz), for formats that store no per-sample time."""
    return start_ns + np.round(np.arange(n, dtype=np.float64) * (NS_PER_S / float(fps))).astype(np.int64)


@runtime_checkable
class FrameSource(Protocol):
    """Lazy access to the frames of one camera stream."""

    def count(self) -> int:
        """Number of frames stored (for video files: counted by demuxing, no decode)."""
        ...

    def read(self, indices: Sequence[int]) -> NDArray[np.uint8]:
        """Decode the frames at ``indices`` -> ``(len(indices), H, W, 3)`` uint8 RGB."""
        ...

    def describe(self) -> str:
        """Where the frames live, for error messages."""
        ...


@dataclass(eq=False)
class CameraStream:
    """One camera's frames (lazy) and their timestamps.

    ``intrinsics`` follows OpenCV's fisheye model when known:
    ``{"model": "fisheye", "K": 3x3, "D": [k1..k4], "width": W, "height": H}``.
    """

    frames: FrameSource
    t_ns: NDArray[np.int64]
    intrinsics: dict[str, Any] | None = None


@dataclass(eq=False)
class ArmTrack:
    """Tracked end-effector pose and gripper width of one arm (see module doc for units)."""

    t_ns: NDArray[np.int64]
    position: NDArray[np.float64]  # (N, 3) m
    quat_xyzw: NDArray[np.float64]  # (N, 4)
    gripper_width: NDArray[np.float64] | None = None  # (M,) m or normalized
    gripper_t_ns: NDArray[np.int64] | None = None  # (M,); None with a gripper means "same as t_ns"
    gripper_normalized: bool = False
    tracking_ok: NDArray[np.bool_] | None = None  # (N,) False where the tracker reported loss

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64).reshape(-1)
        self.position = np.asarray(self.position, dtype=np.float64).reshape(-1, 3)
        self.quat_xyzw = np.asarray(self.quat_xyzw, dtype=np.float64).reshape(-1, 4)
        if self.gripper_width is not None:
            self.gripper_width = np.asarray(self.gripper_width, dtype=np.float64).reshape(-1)
            if self.gripper_t_ns is None:
                self.gripper_t_ns = self.t_ns
            self.gripper_t_ns = np.asarray(self.gripper_t_ns, dtype=np.int64).reshape(-1)
        if self.tracking_ok is not None:
            self.tracking_ok = np.asarray(self.tracking_ok, dtype=bool).reshape(-1)

    @property
    def n_samples(self) -> int:
        return int(self.t_ns.shape[0])

    def usable(self) -> NDArray[np.bool_]:
        """Pose samples to use: finite position and orientation, not flagged lost by the tracker.

        Replay, continuity and export use only these (a SLAM tracker writes zeros for lost frames);
        the pre-check has already bounded how many may be missing and for how long.
        """
        m = min(self.t_ns.shape[0], self.position.shape[0], self.quat_xyzw.shape[0])
        ok = np.isfinite(self.position[:m]).all(axis=1) & np.isfinite(self.quat_xyzw[:m]).all(axis=1)
        ok &= np.linalg.norm(np.where(np.isfinite(self.quat_xyzw[:m]), self.quat_xyzw[:m], 0.0), axis=1) > 1e-6
        if self.tracking_ok is not None:
            ok &= self.tracking_ok[:m] if self.tracking_ok.shape[0] >= m else np.zeros(m, bool)
        return ok

    @property
    def gripper_shares_pose_clock(self) -> bool:
        """True when the gripper was sampled on the pose rows (one clock, one gap check)."""
        return self.gripper_t_ns is self.t_ns or (
            self.gripper_t_ns is not None and np.array_equal(self.gripper_t_ns, self.t_ns)
        )


@dataclass(eq=False)
class Episode:
    """One demonstration: arms, cameras, task text, provenance."""

    episode_id: str
    source: str
    format: str
    arms: dict[str, ArmTrack]
    cameras: dict[str, CameraStream] = field(default_factory=dict)
    task: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)
    #: streams besides the pose this episode's source format holds ("gripper", "video"): what the
    #: pre-check requires (a SLAM csv has no gripper); readers set it
    expects: tuple[str, ...] = ("gripper", "video")

    def __post_init__(self) -> None:
        unknown = set(self.arms) - set(ARM_NAMES)
        if unknown:
            raise ValueError(f"unknown arm names {sorted(unknown)}; expected a subset of {ARM_NAMES}")

    @property
    def arm_names(self) -> list[str]:
        return [a for a in ARM_NAMES if a in self.arms]

    @property
    def n_samples(self) -> int:
        """Pose samples of the longest arm."""
        return max((a.n_samples for a in self.arms.values()), default=0)

    @property
    def duration_s(self) -> float:
        """Span of the pose clock over all arms (s); 0 for fewer than two samples."""
        starts = [int(a.t_ns.min()) for a in self.arms.values() if a.n_samples]
        ends = [int(a.t_ns.max()) for a in self.arms.values() if a.n_samples]
        if not starts:
            return 0.0
        return (max(ends) - min(starts)) / NS_PER_S

    def content_hash(self) -> str:
        """SHA-256 of the episode's content, independent of file path and container format.

        Covers, in a fixed order: task text, per arm the timestamps, positions, quaternions,
        gripper values/timestamps/flag and tracking flags (as float64/int64 bytes), and per camera
        its key and timestamps. Pixels are not hashed (a re-encode of the same video keeps the
        hash); a changed trajectory always changes it.
        """
        h = hashlib.sha256()
        h.update(b"vista-episode-v1\0")
        h.update(self.task.encode("utf-8") + b"\0")
        for name in self.arm_names:
            arm = self.arms[name]
            h.update(name.encode() + b"\0")
            for arr in (arm.t_ns, arm.position, arm.quat_xyzw):
                h.update(np.ascontiguousarray(arr).tobytes())
            if arm.gripper_width is not None:
                h.update(b"g1" if arm.gripper_normalized else b"g0")
                h.update(np.ascontiguousarray(arm.gripper_width, dtype=np.float64).tobytes())
                h.update(np.ascontiguousarray(arm.gripper_t_ns, dtype=np.int64).tobytes())
            if arm.tracking_ok is not None:
                h.update(b"t" + np.ascontiguousarray(arm.tracking_ok).tobytes())
        for key in sorted(self.cameras):
            h.update(b"cam\0" + key.encode() + b"\0")
            h.update(np.ascontiguousarray(self.cameras[key].t_ns, dtype=np.int64).tobytes())
        return h.hexdigest()


@dataclass(frozen=True)
class LoadFailure:
    """An episode (or a whole file) that could not be turned into an :class:`Episode`.

    ``code`` is a pre-check reason code (``unreadable_file`` or ``missing_stream``).
    """

    episode_id: str
    source: str
    format: str
    code: str
    detail: str


class ArrayFrames:
    """Frames held in an indexable array ``(N, H, W, 3)`` (numpy, zarr, ...)."""

    def __init__(self, array: Any, *, bgr: bool = False, start: int = 0, stop: int | None = None, where: str = "array"):
        self._array = array
        self._bgr = bgr
        self._start = start
        self._stop = int(array.shape[0]) if stop is None else stop
        self._where = where

    def count(self) -> int:
        return max(0, self._stop - self._start)

    def read(self, indices: Sequence[int]) -> NDArray[np.uint8]:
        idx = [int(i) for i in indices]
        n = self.count()
        for i in idx:
            if not 0 <= i < n:
                raise IndexError(f"frame {i} out of range [0, {n}) in {self._where}")
        out = np.stack([np.asarray(self._array[self._start + i]) for i in idx]) if idx else np.zeros((0, 0, 0, 3), np.uint8)
        out = out.astype(np.uint8, copy=False)
        return out[..., ::-1].copy() if self._bgr else out

    def describe(self) -> str:
        return self._where


class IndexedFrames:
    """The frames of another source at ``keep`` indices (dropped, reordered or repeated frames)."""

    def __init__(self, base: FrameSource, keep: Sequence[int]):
        self.base, self.keep = base, [int(i) for i in keep]

    def count(self) -> int:
        return len(self.keep)

    def read(self, indices: Sequence[int]) -> NDArray[np.uint8]:
        return self.base.read([self.keep[int(i)] for i in indices])

    def describe(self) -> str:
        return f"indexed view of {self.base.describe()}"


class WindowFrames:
    """The frames of another source from index ``start`` on (a trimmed lead-in).

    ``count()`` is what the base stores past ``start``, so a video shorter than its timestamps
    still shows as a frame-count mismatch.
    """

    def __init__(self, base: FrameSource, start: int):
        self.base, self.start = base, int(start)

    def count(self) -> int:
        return max(0, self.base.count() - self.start)

    def read(self, indices: Sequence[int]) -> NDArray[np.uint8]:
        return self.base.read([self.start + int(i) for i in indices])

    def describe(self) -> str:
        return f"{self.base.describe()} from frame {self.start}" if self.start else self.base.describe()
