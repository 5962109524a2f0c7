"""Faults the synthetic generator can inject, each mapped to the pre-check code that must catch it.

Episode-level faults edit a canonical episode before it is written; file-level faults damage the
written files. Each fault lists the formats that can represent it (a UMI zarr has no timestamps,
so it cannot hold a time gap; a TUM row always has all seven pose values; ...).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from vista_core.episode import NS_PER_S, ArmTrack, CameraStream, Episode
from vista_core.episode import IndexedFrames as SubsetFrames

ALL_WRITERS = ("fastumi_hdf5", "fastumi_hdf5_hands", "fastumi_session", "slam_csv", "umi_zarr", "lerobot_v21", "lerobot_v30",
               "lerobot_umi")
TIMED = ("fastumi_hdf5", "fastumi_session", "slam_csv", "lerobot_v21", "lerobot_umi")


@dataclass(frozen=True)
class Fault:
    name: str
    code: str  # the pre-check reason it must trigger
    writers: tuple[str, ...]
    level: str = "episode"  # or "file"
    dual_arm_only: bool = False


def _copy(ep: Episode) -> Episode:
    out = copy.copy(ep)
    out.arms = {k: copy.copy(a) for k, a in ep.arms.items()}
    out.cameras = {k: copy.copy(c) for k, c in ep.cameras.items()}
    out.metadata = dict(ep.metadata)
    return out


def _arm(ep: Episode) -> tuple[str, ArmTrack]:
    name = ep.arm_names[-1]
    return name, ep.arms[name]


def _cams_on_clock(ep: Episode, t_ns: np.ndarray) -> list[str]:
    return [k for k, c in ep.cameras.items() if c.t_ns is t_ns or np.array_equal(c.t_ns, t_ns)]


def _retime(ep: Episode, name: str, new_t: np.ndarray, keep: np.ndarray | None = None) -> None:
    """Give arm ``name`` new pose times (rows ``keep`` of the old ones); streams on its clock follow."""
    arm = ep.arms[name]
    old_t = arm.t_ns
    cams = _cams_on_clock(ep, old_t)
    shared_grip = arm.gripper_width is not None and arm.gripper_shares_pose_clock
    if keep is not None:
        arm.position, arm.quat_xyzw = arm.position[keep], arm.quat_xyzw[keep]
        if arm.tracking_ok is not None:
            arm.tracking_ok = arm.tracking_ok[keep]
    arm.t_ns = new_t
    if shared_grip:
        arm.gripper_width = arm.gripper_width[keep] if keep is not None else arm.gripper_width
        arm.gripper_t_ns = new_t
    for k in cams:
        cam = ep.cameras[k]
        frames = SubsetFrames(cam.frames, keep) if keep is not None else cam.frames
        ep.cameras[k] = CameraStream(frames=frames, t_ns=new_t, intrinsics=cam.intrinsics)


def _clock_group(ep: Episode, name: str) -> list[str]:
    """Arms recorded on the same clock as ``name`` (one recorder: a clock fault hits them all)."""
    t = ep.arms[name].t_ns
    return [n for n in ep.arm_names if np.array_equal(ep.arms[n].t_ns, t)]


def _window(arm: ArmTrack, seconds: float) -> tuple[int, int]:
    """Sample range of ``seconds`` starting at the middle of the arm's samples."""
    n = arm.n_samples
    period = (arm.t_ns[-1] - arm.t_ns[0]) / max(n - 1, 1) / NS_PER_S
    lo = n // 2
    return lo, min(n - 2, lo + max(1, int(round(seconds / period))))


def time_gap(ep: Episode, rng: np.random.Generator) -> Episode:
    """Drop 0.15 s of rows from one arm (over the 0.10 s pose-gap limit, under the gripper's 0.20 s)."""
    ep = _copy(ep)
    name, arm = _arm(ep)
    lo, hi = _window(arm, 0.15)
    keep = np.r_[0:lo, hi:arm.n_samples]
    new_t = arm.t_ns[keep]
    for n in _clock_group(ep, name):
        _retime(ep, n, new_t, keep)
    return ep


def gripper_gap(ep: Episode, rng: np.random.Generator) -> Episode:
    """Drop 0.35 s of gripper samples (own gripper clock only)."""
    ep = _copy(ep)
    _, arm = _arm(ep)
    n = arm.gripper_width.shape[0]
    period = (arm.gripper_t_ns[-1] - arm.gripper_t_ns[0]) / max(n - 1, 1) / NS_PER_S
    lo = n // 2
    hi = lo + int(round(0.35 / period))
    keep = np.r_[0:lo, hi:n]
    arm.gripper_width, arm.gripper_t_ns = arm.gripper_width[keep], arm.gripper_t_ns[keep].copy()
    return ep


def video_gap(ep: Episode, rng: np.random.Generator) -> Episode:
    """Drop 0.1 s of frames (and their times) from a camera with its own clock."""
    ep = _copy(ep)
    key = sorted(ep.cameras)[-1]
    cam = ep.cameras[key]
    n = cam.frames.count()
    period = (cam.t_ns[-1] - cam.t_ns[0]) / max(n - 1, 1) / NS_PER_S
    lo = n // 2
    keep = np.r_[0:lo, lo + int(round(0.1 / period)):n]
    ep.cameras[key] = CameraStream(frames=SubsetFrames(cam.frames, keep), t_ns=cam.t_ns[keep], intrinsics=cam.intrinsics)
    return ep


def _edit_pose_clock(ep: Episode, edit: Callable[[np.ndarray, int], None]) -> Episode:
    """Apply ``edit(t, k)`` to a copy of one arm's pose times (k = a third in); its clock group follows."""
    ep = _copy(ep)
    name, arm = _arm(ep)
    t = arm.t_ns.copy()
    edit(t, arm.n_samples // 3)
    for n in _clock_group(ep, name):
        _retime(ep, n, t)
    return ep


def _swap(t: np.ndarray, k: int) -> None:
    t[k], t[k + 1] = t[k + 1], t[k]


def _repeat(t: np.ndarray, k: int) -> None:
    t[k + 1] = t[k]


def non_monotonic(ep: Episode, rng: np.random.Generator) -> Episode:
    """Swap two consecutive pose timestamps."""
    return _edit_pose_clock(ep, _swap)


def duplicate_timestamps(ep: Episode, rng: np.random.Generator) -> Episode:
    """Repeat one pose timestamp."""
    return _edit_pose_clock(ep, _repeat)


def non_finite(ep: Episode, rng: np.random.Generator) -> Episode:
    ep = _copy(ep)
    _, arm = _arm(ep)
    arm.position = arm.position.copy()
    k = arm.n_samples // 2
    arm.position[k:k + 3] = np.nan
    return ep


def bad_quaternion(ep: Episode, rng: np.random.Generator) -> Episode:
    """Scale a few quaternions by 1.3 (|q| = 1.3, far outside the 0.01 tolerance)."""
    ep = _copy(ep)
    _, arm = _arm(ep)
    arm.quat_xyzw = arm.quat_xyzw.copy()
    k = arm.n_samples // 2
    arm.quat_xyzw[k:k + 5] *= 1.3
    return ep


def tracking_jump(ep: Episode, rng: np.random.Generator) -> Episode:
    """A relocalisation jump: 0.25 m offset for 0.3 s (flagged lost where the format has flags)."""
    ep = _copy(ep)
    _, arm = _arm(ep)
    lo, hi = _window(arm, 0.3)
    arm.position = arm.position.copy()
    arm.position[lo:hi] += np.array([0.25, 0.0, 0.0])
    if ep.format == "slam_csv" or ep.metadata.get("writer") == "slam_csv":
        ok = np.ones(arm.n_samples, bool) if arm.tracking_ok is None else arm.tracking_ok.copy()
        ok[lo:hi] = False
        arm.tracking_ok = ok
    return ep


def too_short(ep: Episode, rng: np.random.Generator) -> Episode:
    """Keep the first 6 samples (minimum is 10)."""
    ep = _copy(ep)
    for name in ep.arm_names:
        arm = ep.arms[name]
        keep = np.arange(min(6, arm.n_samples))
        if arm.gripper_width is not None and not arm.gripper_shares_pose_clock:
            gkeep = arm.gripper_t_ns <= arm.t_ns[keep[-1]]
            arm.gripper_width, arm.gripper_t_ns = arm.gripper_width[gkeep], arm.gripper_t_ns[gkeep]
        own_cams = [k for k in ep.cameras if k.startswith(name) and k not in _cams_on_clock(ep, arm.t_ns)]
        for k in own_cams:
            cam = ep.cameras[k]
            ck = np.flatnonzero(cam.t_ns <= arm.t_ns[keep[-1]])
            ep.cameras[k] = CameraStream(frames=SubsetFrames(cam.frames, ck), t_ns=cam.t_ns[ck], intrinsics=cam.intrinsics)
        _retime(ep, name, arm.t_ns[keep], keep)
    return ep


def missing_camera(ep: Episode, rng: np.random.Generator) -> Episode:
    ep = _copy(ep)
    ep.cameras = {}
    return ep


def missing_gripper(ep: Episode, rng: np.random.Generator) -> Episode:
    ep = _copy(ep)
    for arm in ep.arms.values():
        arm.gripper_width = None
        arm.gripper_t_ns = None
    return ep


def camera_frames_short(ep: Episode, rng: np.random.Generator) -> Episode:
    """The last 5 frames of one camera are missing while its timestamps remain."""
    ep = _copy(ep)
    key = sorted(ep.cameras)[-1]
    cam = ep.cameras[key]
    ep.cameras[key] = CameraStream(frames=SubsetFrames(cam.frames, range(cam.frames.count() - 5)), t_ns=cam.t_ns,
                                   intrinsics=cam.intrinsics)
    return ep


def arms_not_overlapping(ep: Episode, rng: np.random.Generator) -> Episode:
    """Shift the right arm's clocks (pose, gripper, its cameras) by half the episode's span."""
    ep = _copy(ep)
    arm = ep.arms["right"]
    shift = np.int64((arm.t_ns[-1] - arm.t_ns[0]) // 2 * 3)
    own = {k: c for k, c in ep.cameras.items() if k.startswith("right")}
    if arm.gripper_width is not None and not arm.gripper_shares_pose_clock:
        arm.gripper_t_ns = arm.gripper_t_ns + shift
    for k, c in own.items():
        if not (c.t_ns is arm.t_ns or np.array_equal(c.t_ns, arm.t_ns)):
            ep.cameras[k] = CameraStream(frames=c.frames, t_ns=c.t_ns + shift, intrinsics=c.intrinsics)
    _retime(ep, "right", arm.t_ns + shift)
    return ep


# ------------------------------------------------------------------------------ file level


def truncate_file(path: Path, rng: np.random.Generator) -> None:
    """Cut the main file of a written episode to 60 % of its size (mid-record)."""
    target = _main_file(path)
    data = target.read_bytes()
    cut = int(len(data) * 0.6)
    if target.suffix in (".txt", ".csv"):
        # the cut leaves the last record with two fields, so it cannot parse as a whole row
        line = data.rfind(b"\n", 0, cut) + 1
        seps = [i for i in range(line, min(len(data), line + 400)) if data[i:i + 1] in (b" ", b",")]
        cut = seps[1] if len(seps) > 1 else cut
    target.write_bytes(data[:cut])


def corrupt_file(path: Path, rng: np.random.Generator) -> None:
    """Overwrite the main file's first 4 KiB (headers, signatures) with random bytes."""
    target = _main_file(path)
    data = bytearray(target.read_bytes())
    n = min(4096, len(data))
    data[:n] = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    target.write_bytes(bytes(data))


def corrupt_video(path: Path, rng: np.random.Generator) -> None:
    """Replace every video file's bytes under ``path`` with noise of the same length."""
    videos = sorted(Path(path).rglob("*.mp4")) if Path(path).is_dir() else sorted(Path(path).parent.rglob("*.mp4"))
    if not videos:
        raise ValueError(f"no video under {path}")
    for v in videos:
        v.write_bytes(rng.integers(0, 256, v.stat().st_size, dtype=np.uint8).tobytes())


def _main_file(path: Path) -> Path:
    path = Path(path)
    if path.is_file():
        return path
    for pattern in ("**/merged_trajectory.txt", "**/camera_trajectory.csv", "data/**/*.parquet"):
        hits = sorted(path.glob(pattern))
        if hits:
            return hits[0]
    raise ValueError(f"no main file under {path}")


EPISODE_FAULTS: dict[str, Callable[[Episode, np.random.Generator], Episode]] = {
    "time_gap": time_gap,
    "gripper_gap": gripper_gap,
    "video_gap": video_gap,
    "non_monotonic": non_monotonic,
    "duplicate_timestamps": duplicate_timestamps,
    "non_finite": non_finite,
    "bad_quaternion": bad_quaternion,
    "tracking_jump": tracking_jump,
    "too_short": too_short,
    "missing_camera": missing_camera,
    "missing_gripper": missing_gripper,
    "camera_frames_short": camera_frames_short,
    "arms_not_overlapping": arms_not_overlapping,
}
FILE_FAULTS: dict[str, Callable[[Path, np.random.Generator], None]] = {
    "truncated_file": truncate_file,
    "corrupt_file": corrupt_file,
    "undecodable_video": corrupt_video,
}

FAULTS: dict[str, Fault] = {f.name: f for f in (
    Fault("time_gap", "pose_gap", TIMED),
    Fault("gripper_gap", "gripper_gap", ("fastumi_session",)),
    Fault("video_gap", "video_gap", ("fastumi_session",)),
    Fault("non_monotonic", "timestamps_not_monotonic", TIMED),
    Fault("duplicate_timestamps", "timestamps_not_monotonic", TIMED),
    Fault("non_finite", "non_finite", ALL_WRITERS),
    Fault("bad_quaternion", "bad_quaternion", ("fastumi_hdf5", "fastumi_hdf5_hands", "fastumi_session", "slam_csv", "lerobot_v21",
                                               "lerobot_v30")),
    Fault("tracking_jump", "tracking_lost", ALL_WRITERS),
    Fault("too_short", "too_short", ALL_WRITERS),
    Fault("missing_camera", "missing_stream", ("fastumi_hdf5", "fastumi_hdf5_hands", "fastumi_session", "slam_csv", "umi_zarr",
                                               "lerobot_v21", "lerobot_umi")),
    Fault("missing_gripper", "missing_stream", ("fastumi_hdf5", "fastumi_session", "umi_zarr")),
    Fault("camera_frames_short", "video_frame_count", ("fastumi_session", "slam_csv", "lerobot_v21", "lerobot_umi")),
    Fault("camera_frames_short_array", "length_mismatch", ("fastumi_hdf5", "fastumi_hdf5_hands")),
    Fault("arms_not_overlapping", "arms_not_overlapping", ("fastumi_hdf5", "fastumi_session"), dual_arm_only=True),
    Fault("truncated_file", "unreadable_file", ("fastumi_hdf5", "fastumi_hdf5_hands", "fastumi_session", "slam_csv", "umi_zarr",
                                                "lerobot_v21", "lerobot_umi"), level="file"),
    Fault("corrupt_file", "unreadable_file", ("fastumi_hdf5", "fastumi_hdf5_hands", "umi_zarr"), level="file"),
    Fault("undecodable_video", "video_unreadable", ("fastumi_session", "slam_csv", "lerobot_v21", "lerobot_v30", "lerobot_umi"),
          level="file"),
)}
EPISODE_FAULTS["camera_frames_short_array"] = camera_frames_short
