"""UMI SLAM output ``camera_trajectory.csv`` (one file per raw video), as ORB-SLAM3 writes it.

Columns: ``frame_idx,timestamp,state,is_lost,is_keyframe,x,y,z,q_x,q_y,q_z,q_w``. As UMI's
ORB-SLAM3 step writes them: ``frame_idx`` and ``state`` integers, ``timestamp`` seconds from the
video start with 6 decimals, ``is_lost``/``is_keyframe`` the words ``true``/``false`` (0/1 are
accepted too), position in metres (SLAM map frame) and quaternion xyzw with 9 decimals. One row per
video frame. Consecutive quaternions may differ in sign (q and -q are one rotation).

ORB-SLAM3's tracking state: 2 = OK; 1 = NOT_INITIALIZED, 3 = RECENTLY_LOST, 4 = LOST (and 0/-1
before any image). ``is_lost`` alone misses RECENTLY_LOST, so:

- frames before the tracker first reaches state 2 are the **lead-in** (state 1 with a zero pose
  while the map initialises): they are trimmed, as UMI's own pipeline drops them, and the count is
  reported in ``metadata["reader_notes"]`` instead of being counted as tracking loss;
- after that, a sample counts as tracked only when ``state == 2`` and not ``is_lost``.

UMI's session layout puts each demo in ``demos/demo_*/`` with ``raw_video.mp4`` (attached as the
wrist camera, frame k = row k) and usually ``imu_data.json``; ``camera_trajectory.csv`` exists only
where SLAM localised the demo. A demo folder without it is read as one failed episode
(``missing_stream``), so the list of demos SLAM lost is never silently empty. UMI's
``mapping_camera_trajectory.csv`` (the mapping video's trajectory) is read the same way.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Iterator

import numpy as np

from vista_core.episode import ArmTrack, CameraStream, Episode, WindowFrames, seconds_to_ns
from vista_core.formats.base import FormatSpec, LoadResult, NotRepresentable, ReadOptions, RowBuffer, failure
from vista_core.video import VideoFrames, write_video

NAME = "slam_csv"
COLUMNS = ("frame_idx", "timestamp", "state", "is_lost", "is_keyframe", "x", "y", "z", "q_x", "q_y", "q_z", "q_w")
TRACKING_OK_STATE = 2
NOT_INITIALIZED_STATE = 1
RECENTLY_LOST_STATE = 3
LOST_STATE = 4
VIDEO_NAME = "raw_video.mp4"
IMU_NAME = "imu_data.json"
CSV_SUFFIX = "camera_trajectory.csv"
_BOOLS = {"true": True, "false": False, "1": True, "0": False}


def _is_demo_folder(path: Path) -> bool:
    """A UMI demo folder: ``raw_video.mp4`` plus ``imu_data.json`` or a ``demo_*`` name."""
    return (path / VIDEO_NAME).is_file() and ((path / IMU_NAME).is_file() or path.name.startswith("demo"))


def _trajectory_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.name.lower().endswith(CSV_SUFFIX))


def detect(path: Path) -> bool:
    """The csv itself, or a UMI demo folder that SLAM left without one (a failed episode)."""
    if path.is_file():
        return path.name.lower().endswith(CSV_SUFFIX)
    return path.is_dir() and _is_demo_folder(path) and not _trajectory_files(path)


def _bool(text: str, lineno: int, column: str) -> bool:
    try:
        return _BOOLS[text.strip().lower()]
    except KeyError:
        raise ValueError(f"line {lineno}: {column} is {text.strip()!r}, expected true/false (or 1/0)") from None


def _float(text: str) -> float:
    t = text.strip()
    return np.nan if t.lower() in ("", "nan") else float(t)


def _parse(path: Path, max_rows: int) -> np.ndarray:
    """Rows as an (N, 12) float array in :data:`COLUMNS` order (booleans as 0/1)."""
    with open(path, newline="", encoding="utf-8-sig") as fh:  # a byte-order mark (Excel, Windows tools) is read, not a column name
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or not any(h.strip() for h in header):
            raise _Empty("empty file")
        header = [h.strip() for h in header]
        missing = [c for c in COLUMNS if c not in header]
        if missing:
            raise ValueError(f"missing columns {missing} (header: {','.join(header)[:200]})")
        col = [header.index(c) for c in COLUMNS]
        rows = RowBuffer(len(COLUMNS), max_rows, path.name)
        for lineno, r in enumerate(reader, 2):
            if not r or not any(x.strip() for x in r):
                continue
            if len(r) != len(header):
                raise ValueError(f"line {lineno}: {len(r)} fields, expected {len(header)}")
            v = [r[c] for c in col]
            rows.add([float(int(v[0])), float(v[1]), float(int(v[2])), float(_bool(v[3], lineno, "is_lost")),
                      float(_bool(v[4], lineno, "is_keyframe")), *(_float(x) for x in v[5:])])
    return rows.array()


class _Empty(Exception):
    pass


def _frame_times(frame_idx: np.ndarray, t_s: np.ndarray, lost: np.ndarray) -> tuple[np.ndarray, int, float]:
    """Times with lost rows' restored: ORB-SLAM3 logs a lost frame with the previous frame's
    timestamp, while a tracked frame's is ``frame_idx / fps`` from the video start. When the tracked
    rows fit ``t = t0 + frame_idx / fps`` (within 0.1 ms), lost rows get their frame's time from that
    line. Returns (times s, rows restored, fps)."""
    good = ~lost & np.isfinite(t_s)
    if good.sum() < 2 or not lost.any():
        return t_s, 0, 0.0
    slope, t0 = np.polyfit(frame_idx[good], t_s[good], 1)
    if not slope > 0 or np.max(np.abs(t0 + slope * frame_idx[good] - t_s[good])) > 1e-4:
        return t_s, 0, 0.0  # not one frame clock: keep what the file says (the pre-check judges it)
    pred = t0 + slope * frame_idx
    fix = lost & ~(np.abs(pred - t_s) <= 1e-4)
    out = t_s.copy()
    out[fix] = np.round(pred[fix], 6)
    return out, int(fix.sum()), 1.0 / slope


def read(path: Path, episode_id: str, opts: ReadOptions) -> Iterator[LoadResult]:
    if path.is_dir():  # a demo folder SLAM did not localise
        yield failure(episode_id, path, NAME, "missing_stream",
                      f"{path.name}: no camera_trajectory.csv beside {VIDEO_NAME} (SLAM did not localise this demo)")
        return
    try:
        a = _parse(path, opts.max_samples)
    except _Empty as exc:
        yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name}: {exc}")
        return
    except Exception as exc:
        yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name}: {type(exc).__name__}: {exc}")
        return
    if a.shape[0] == 0:
        yield failure(episode_id, path, NAME, "missing_stream", f"{path.name}: header only, no frames")
        return
    state, lost = a[:, 2].astype(np.int64), a[:, 3] != 0
    ok_rows = np.flatnonzero(state == TRACKING_OK_STATE)
    if ok_rows.size == 0:
        yield failure(episode_id, path, NAME, "tracking_lost",
                      f"{path.name}: SLAM never reached tracking state 2 in {a.shape[0]} frames")
        return
    lead = int(ok_rows[0])
    notes = []
    if lead:
        notes.append(f"slam lead-in: trimmed {lead} frame(s) before tracking initialised "
                     f"({a[lead, 1] - a[0, 1]:.3f}s; UMI's pipeline drops them)")
    a, state, lost = a[lead:], state[lead:], lost[lead:]
    t_s, n_fixed, rate = _frame_times(a[:, 0], a[:, 1], lost)
    if n_fixed:
        notes.append(f"{n_fixed} lost row(s) carried the previous row's timestamp (as ORB-SLAM3 writes them); "
                     f"their times were restored from frame_idx at {rate:.3f} fps")
    t_ns = seconds_to_ns(t_s)
    arm = ArmTrack(t_ns=t_ns, position=a[:, 5:8], quat_xyzw=a[:, 8:12], tracking_ok=(state == TRACKING_OK_STATE) & ~lost)
    cameras = {}
    video = path.parent / VIDEO_NAME
    if video.exists():
        cameras[f"{opts.single_arm}_wrist"] = CameraStream(frames=WindowFrames(VideoFrames(video), lead), t_ns=t_ns)
    yield Episode(episode_id=episode_id, source=str(path), format=NAME, arms={opts.single_arm: arm},
                  cameras=cameras, task=opts.task, expects=("video",),
                  metadata={"slam_lead_in_frames": lead, "keyframes": int(a[:, 4].sum()), "reader_notes": notes})


def write(episode: Episode, path: Path, *, fps: float = 59.94, lead_in: int = 3, recently_lost_frames: int = 5) -> Path:
    """Write a single-arm episode as ORB-SLAM3 writes it: ``<path>/camera_trajectory.csv`` +
    ``raw_video.mp4`` + a stub ``imu_data.json`` (UMI's demo folder).

    As UMI's ORB-SLAM3 fork (``System::SaveTrajectoryCSV``) writes it: fixed notation, times with
    6 decimals and poses with 9, booleans as the words ``true``/``false``, one row per video frame.
    ``lead_in`` frames before the episode are logged as NOT_INITIALIZED (state 1) lost rows
    (``true,false,0,0,0,0,0,0,0`` with time 0) over a copy of the first video frame, as the tracker
    logs them while its map initialises; the reader trims them. Times are video times: the file
    starts at 0 s, so the episode's clock is shifted to begin ``lead_in`` frame periods in. Samples
    the episode flags untracked are RECENTLY_LOST rows (state 3, ``is_lost=false``, the pose kept --
    the case ``is_lost`` alone misses) for up to ``recently_lost_frames`` frames, then LOST rows
    (state 4, zero pose, the previous row's time, as ORB-SLAM3 logs them).
    """
    if len(episode.arms) != 1:
        raise NotRepresentable("camera_trajectory.csv holds one camera trajectory")
    (arm_name, arm), = episode.arms.items()
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    n = arm.n_samples
    if arm.position.shape[0] != n or arm.quat_xyzw.shape[0] != n:
        raise NotRepresentable("a csv row needs a time, a position and an orientation")
    ok = arm.tracking_ok if arm.tracking_ok is not None else np.ones(n, bool)
    period_ns = int(np.median(np.diff(arm.t_ns))) if n > 1 else int(round(1e9 / fps))
    # video time: the lead-in starts the file at 0 s, the episode follows it
    t_file = (arm.t_ns - (int(arm.t_ns[0]) if n else 0)) + lead_in * period_ns
    with open(path / "camera_trajectory.csv", "w", newline="") as fh:
        fh.write(",".join(COLUMNS) + "\n")
        for i in range(lead_in):  # logged before any frame time: ORB-SLAM3 repeats an empty time
            fh.write(f"{i},0.000000,{NOT_INITIALIZED_STATE},true,false,0,0,0,0,0,0,0\n")
        last_t, run = 0.0, 0
        for k in range(n):
            run = 0 if ok[k] else run + 1
            if run > recently_lost_frames:  # LOST: is_lost, a zero pose, the previous row's time
                fh.write(f"{lead_in + k},{last_t:.6f},{LOST_STATE},true,false,0,0,0,0,0,0,0\n")
                continue
            last_t = t_file[k] / 1e9
            state = TRACKING_OK_STATE if ok[k] else RECENTLY_LOST_STATE
            fh.write(f"{lead_in + k},{last_t:.6f},{state},false,{'true' if k % 10 == 0 else 'false'},"
                     + ",".join(f"{v:.9f}" for v in (*arm.position[k], *arm.quat_xyzw[k])) + "\n")
    (path / IMU_NAME).write_text(json.dumps({"1": {"streams": {}}}))
    cam = episode.cameras.get(f"{arm_name}_wrist")
    if cam is not None:
        frames = cam.frames.read(range(cam.frames.count()))
        if lead_in and len(frames):
            frames = np.concatenate([np.repeat(frames[:1], lead_in, axis=0), frames])
        write_video(path / VIDEO_NAME, frames, fps)
    return path / "camera_trajectory.csv"


FORMAT = FormatSpec(name=NAME, is_dir_format=False, detect=detect, read=read, carries_gripper=False,
                    extensions=(CSV_SUFFIX,))
