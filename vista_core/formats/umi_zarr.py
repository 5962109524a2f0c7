"""UMI ``dataset.zarr.zip``: diffusion-policy's ReplayBuffer in a zarr v2 ZipStore.

Layout (many episodes per file)::

    meta/episode_ends              (E,) int64 cumulative end index of each episode
    data/robot{i}_eef_pos          (N, 3) m
    data/robot{i}_eef_rot_axis_angle (N, 3) rotation vector (rad)
    data/robot{i}_gripper_width    (N, 1) m
    data/robot{i}_demo_start_pose  (N, 6), data/robot{i}_demo_end_pose (N, 6)
    data/camera{j}_rgb             (N, H, W, 3) uint8, JPEG-XL chunks (imagecodecs)

robot0 = right arm, robot1 = left arm; camera j is robot j's wrist camera. There are no per-frame
timestamps: sample k of an episode is at ``k / fps`` with fps from ``ReadOptions.fps``, else the
root attribute ``fps`` (which our writer sets), else 59.94 Hz (UMI's GoPro rate); a
``data/timestamp`` array (s) wins when present. A structure that cannot be trusted (``episode_ends``
decreasing, an episode declaring more than ``ReadOptions.max_samples`` samples, a pose array whose
chunks are not stored) makes the whole file one ``unreadable_file`` failure, before any slice. Task text: the root attribute ``episode_tasks``
(our writer's) else ``ReadOptions.task`` (UMI datasets hold one task each). Arrays are read lazily: an
episode's slice is loaded when the episode is yielded, images only when frames are read.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from vista_core.episode import ArmTrack, ArrayFrames, CameraStream, Episode, seconds_to_ns, uniform_timestamps_ns
from vista_core.formats.base import FormatSpec, LoadResult, NotRepresentable, ReadOptions, check_fps, failure
from vista_core.rotations import quat_to_rotvec, rotvec_to_quat

NAME = "umi_zarr"
UMI_FPS = 59.94
_ROBOT_ARM = {0: "right", 1: "left"}


_codecs_registered = False


def register_codecs() -> None:
    """Register imagecodecs' numcodecs codecs (JPEG-XL among them) once per process."""
    global _codecs_registered
    if not _codecs_registered:
        from imagecodecs.numcodecs import register_codecs as _register

        _register(verbose=False)
        _codecs_registered = True


def detect(path: Path) -> bool:
    name = path.name.lower()
    if path.is_file():
        return name.endswith(".zarr.zip")
    return path.is_dir() and name.endswith(".zarr") and (path / ".zgroup").exists()


def _open(path: Path, mode: str = "r"):
    import zarr

    register_codecs()
    if path.is_dir():
        store = zarr.DirectoryStore(str(path))
    else:
        store = zarr.ZipStore(str(path), mode=mode)
    return store, zarr.open_group(store, mode=mode)


class _Opened:
    """Read-only containers kept open, at most ``size``, keyed by (path, size, mtime): a zip of
    many chunks costs about a second to open (its central directory), and reading N episodes
    or frame batches of one container would pay it N times. A container that changed on disk
    is opened afresh; one evicted is closed. A forked child never reads through its parent's
    open files (their offset is shared between the processes): it opens its own."""

    def __init__(self, size: int = 4):
        import os
        import threading
        from collections import OrderedDict

        self.size, self.lock, self.items, self.pid = size, threading.Lock(), OrderedDict(), os.getpid()

    def get(self, path: Path):
        import os

        st = Path(path).stat()
        key = (str(Path(path).resolve()), st.st_size, st.st_mtime_ns)
        with self.lock:
            if self.pid != os.getpid():  # forked: the parent's stores are the parent's
                self.items, self.pid = type(self.items)(), os.getpid()
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key][1]
            opened = _open(Path(path))
            self.items[key] = opened
            while len(self.items) > self.size:
                self.items.popitem(last=False)[1][0].close()
            return opened[1]


_OPENED = _Opened()


def read(path: Path, episode_id: str, opts: ReadOptions) -> Iterator[LoadResult]:
    try:
        root = _OPENED.get(path)
        ends = _ends(root)
        data = root["data"]
        keys = set(data.array_keys())
    except _Layout as exc:
        yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name}: {exc}")
        return
    except Exception as exc:
        yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name} is not a readable UMI zarr ReplayBuffer: {exc}")
        return
    problem = _check_layout(ends, data, keys, opts)
    if problem:
        yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name}: {problem}")
        return
    robots = sorted(int(m.group(1)) for k in keys if (m := re.fullmatch(r"robot(\d+)_eef_pos", k)))
    try:
        fps = opts.fps or check_fps(root.attrs.get("fps", UMI_FPS), "the root attribute fps")
    except ValueError as exc:
        yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name}: {exc}")
        return
    tasks = list(root.attrs.get("episode_tasks", []))
    starts = np.concatenate([[0], ends[:-1]])
    for k, (lo, hi) in enumerate(zip(starts, ends)):
        eid = f"{episode_id}#{k:04d}"
        if not robots:
            yield failure(eid, path, NAME, "missing_stream", "no data/robot*_eef_pos arrays (pose stream)")
            continue
        try:
            ep = _episode(path, eid, data, keys, robots, int(lo), int(hi), fps)
            ep.task = str(tasks[k]) if k < len(tasks) else opts.task
            yield ep
        except _Missing as miss:
            yield failure(eid, path, NAME, "missing_stream", str(miss))
        except Exception as exc:
            yield failure(eid, path, NAME, "unreadable_file", f"episode {k}: {type(exc).__name__}: {exc}")


def list_ids(path: Path, episode_id: str, opts: ReadOptions) -> Iterator[str]:
    """The episode ids from ``meta/episode_ends`` alone; the container's own id when its structure
    is not one the reader accepts (the read then says why)."""
    root = _OPENED.get(path)
    try:
        ends = _ends(root)
    except _Layout:
        return iter([episode_id])  # the read says why
    data = root["data"]
    if _check_layout(ends, data, set(data.array_keys()), opts) or not ends.size:
        return iter([episode_id])
    return iter([f"{episode_id}#{k:04d}" for k in range(ends.size)])


class _Missing(Exception):
    pass


class _Layout(Exception):
    """``meta/episode_ends`` is not what a ReplayBuffer writes (the text says how)."""


def _ends(root) -> np.ndarray:
    """``meta/episode_ends`` as int64 cumulative ends; :class:`_Layout` when it cannot be one."""
    arr = root["meta/episode_ends"]
    if arr.chunks and 0 in arr.chunks:
        raise _Layout(f"meta/episode_ends declares chunks {arr.chunks} (a chunk size of 0)")
    raw = np.asarray(arr[:])
    if raw.dtype.kind not in "iu":
        raise _Layout(f"meta/episode_ends has dtype {raw.dtype}: a ReplayBuffer stores integer sample counts")
    if raw.size == 0:
        raise _Layout("meta/episode_ends is empty: the file declares no episode")
    return raw.astype(np.int64)


def _check_layout(ends: np.ndarray, data, keys: set[str], opts: ReadOptions) -> str | None:
    """What makes the ReplayBuffer's structure unusable, before any episode is sliced; None if fine.

    ``meta/episode_ends`` must be one non-decreasing run of cumulative ends starting at >= 0
    (diffusion-policy's ReplayBuffer); no episode may declare more than ``opts.max_samples``
    samples; a pose array must store the chunks its shape declares (a forged shape over an empty
    store is refused before it is allocated).
    """
    if ends.ndim != 1:
        return f"meta/episode_ends has shape {ends.shape}, expected (E,) cumulative ends"
    if ends.size and (ends[0] < 0 or np.any(np.diff(ends) < 0)):
        shown = ", ".join(str(int(e)) for e in ends[:8]) + (", ..." if ends.size > 8 else "")
        return (f"meta/episode_ends [{shown}] is not non-decreasing: not a diffusion-policy ReplayBuffer layout "
                f"(episodes would overlap)")
    lengths = np.diff(np.concatenate([[0], ends])) if ends.size else ends
    if lengths.size and int(lengths.max()) > opts.max_samples:
        return f"an episode declares {int(lengths.max())} samples, more than the {opts.max_samples} an episode may have"
    for k in sorted(keys):
        if not k.endswith(("_eef_pos", "_eef_rot_axis_angle")):  # never all fill value in a real file
            continue
        arr = data[k]
        if arr.nchunks_initialized < arr.nchunks:
            return f"data/{k} declares shape {arr.shape} but stores {arr.nchunks_initialized} of its {arr.nchunks} chunks"
        if ends.size and arr.shape and int(ends[-1]) != arr.shape[0]:  # a ReplayBuffer's arrays end where its last episode does
            last = int(ends[-1])
            return (f"meta/episode_ends ends at sample {last} but data/{k} holds {arr.shape[0]}: "
                    + (f"samples {last}-{arr.shape[0]} belong to no episode" if last < arr.shape[0]
                       else f"episodes run {last - arr.shape[0]} samples past the data"))
    return None


def _episode(path: Path, eid: str, data, keys: set[str], robots: list[int], lo: int, hi: int, fps: float) -> Episode:
    n = hi - lo
    if "timestamp" in keys:
        t_ns = seconds_to_ns(np.asarray(data["timestamp"][lo:hi]).reshape(-1))
    else:
        t_ns = uniform_timestamps_ns(n, fps)
    arms: dict[str, ArmTrack] = {}
    cameras: dict[str, CameraStream] = {}
    for i in robots:
        arm_name = _ROBOT_ARM.get(i)
        if arm_name is None:
            raise ValueError(f"robot{i}: only robot0 (right) and robot1 (left) are supported")
        rot_key = f"robot{i}_eef_rot_axis_angle"
        if rot_key not in keys:
            raise _Missing(f"no data/{rot_key} (orientation stream)")
        pos = np.asarray(data[f"robot{i}_eef_pos"][lo:hi], dtype=np.float64)
        rot = np.asarray(data[rot_key][lo:hi], dtype=np.float64)
        grip_key = f"robot{i}_gripper_width"
        gripper = np.asarray(data[grip_key][lo:hi], dtype=np.float64).reshape(-1) if grip_key in keys else None
        # arrays shorter than episode_ends says are kept short: the pre-check reports the mismatch
        quat = rotvec_to_quat(rot) if rot.size else np.zeros((0, 4))
        arms[arm_name] = ArmTrack(t_ns=t_ns, position=pos, quat_xyzw=quat, gripper_width=gripper)
        cam_key = f"camera{i}_rgb"
        if cam_key in keys:
            arr = data[cam_key]
            stop = min(hi, int(arr.shape[0]))
            cameras[f"{arm_name}_wrist"] = CameraStream(
                frames=_ZarrFrames(path, cam_key, lo, stop), t_ns=t_ns
            )
    return Episode(episode_id=eid, source=str(path), format=NAME, arms=arms, cameras=cameras, metadata={"fps": fps, "index_range": [lo, hi]})


class _ZarrFrames:
    """Frames ``[start, stop)`` of ``data/<key>``; the store is opened per read."""

    def __init__(self, path: Path, key: str, start: int, stop: int):
        self.path, self.key, self.start, self.stop = Path(path), key, start, stop

    def count(self) -> int:
        return max(0, self.stop - self.start)

    def read(self, indices: Sequence[int]):
        root = _OPENED.get(self.path)
        return ArrayFrames(root["data"][self.key], start=self.start, stop=self.stop, where=self.describe()).read(indices)

    def describe(self) -> str:
        return f"{self.path}:data/{self.key}[{self.start}:{self.stop}]"


def write(episodes: Sequence[Episode], path: Path, *, fps: float = UMI_FPS, jpegxl_level: int = 90) -> Path:
    """Write episodes into one ``dataset.zarr.zip`` (JPEG-XL images, UMI's layout).

    The format has no timestamps: every arm must be sampled at ``fps`` from its first sample.
    """
    import zarr
    from imagecodecs.numcodecs import Jpegxl

    register_codecs()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arm_robot = {"right": 0, "left": 1}
    cols: dict[str, list[np.ndarray]] = {}
    ends: list[int] = []
    total = 0
    for stream in ("gripper", "camera"):
        have = {_has(ep, stream) for ep in episodes}
        if len(have) > 1:
            raise NotRepresentable(f"one zarr array holds every episode's {stream}: all episodes need it, or none")
    for ep in episodes:
        n = ep.n_samples
        for arm_name, arm in ep.arms.items():
            expect = uniform_timestamps_ns(arm.n_samples, fps, int(arm.t_ns[0]) if arm.n_samples else 0)
            if not np.array_equal(arm.t_ns, expect):
                raise NotRepresentable("UMI zarr has no timestamps: samples must be uniform at fps")
            i = arm_robot[arm_name]
            cols.setdefault(f"robot{i}_eef_pos", []).append(arm.position)
            cols.setdefault(f"robot{i}_eef_rot_axis_angle", []).append(quat_to_rotvec(arm.quat_xyzw))
            if arm.gripper_width is not None:
                cols.setdefault(f"robot{i}_gripper_width", []).append(arm.gripper_width[:, None])
            pose6 = np.concatenate([arm.position, quat_to_rotvec(arm.quat_xyzw)], axis=1)
            cols.setdefault(f"robot{i}_demo_start_pose", []).append(np.repeat(pose6[:1], arm.n_samples, 0))
            cols.setdefault(f"robot{i}_demo_end_pose", []).append(np.repeat(pose6[-1:], arm.n_samples, 0))
            cam = ep.cameras.get(f"{arm_name}_wrist")
            if cam is not None:
                cols.setdefault(f"camera{i}_rgb", []).append(cam.frames.read(range(cam.frames.count())))
        total += n
        ends.append(total)
    if path.exists():
        path.unlink()
    store = zarr.ZipStore(str(path), mode="w")
    try:
        root = zarr.group(store=store)
        # our additions; UMI's own files have neither (59.94 Hz, one task per dataset)
        # a zip store appends every write: set all attributes in one
        root.attrs.put({"fps": float(fps), "episode_tasks": [ep.task for ep in episodes]})
        meta = root.require_group("meta")
        meta.array("episode_ends", np.asarray(ends, dtype=np.int64))
        data = root.require_group("data")
        for key, parts in cols.items():
            arr = np.concatenate(parts, axis=0)
            if key.endswith("_rgb"):
                data.array(key, arr, chunks=(1, *arr.shape[1:]), compressor=Jpegxl(level=jpegxl_level))
            else:
                data.array(key, arr.astype(np.float32 if "pose" in key or "eef" in key or "gripper" in key else arr.dtype))
    finally:
        store.close()
    return path


def _has(ep: Episode, stream: str) -> bool:
    if stream == "gripper":
        return all(a.gripper_width is not None for a in ep.arms.values())
    return all(f"{a}_wrist" in ep.cameras for a in ep.arm_names)


FORMAT = FormatSpec(name=NAME, is_dir_format=False, detect=detect, read=read, extensions=(".zarr.zip",), list_ids=list_ids)
