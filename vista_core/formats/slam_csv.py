"""UMI SLAM output ``camera_trajectory.csv`` (one file per raw video).

Columns: ``frame_idx,timestamp,state,is_lost,is_keyframe,x,y,z,q_x,q_y,q_z,q_w`` -- timestamp in
seconds from the video start, position in metres (SLAM map frame), quaternion xyzw. ORB-SLAM3's
tracking state: 2 = OK; 1 = NOT_INITIALIZED, 3 = RECENTLY_LOST, 4 = LOST. ``is_lost`` alone misses
RECENTLY_LOST, so a sample counts as tracked only when ``state == 2`` and not ``is_lost``.

The file holds the camera pose only (single arm, no gripper). A sibling ``raw_video.mp4`` (UMI's
demo folder layout) is attached as the wrist camera, one frame per row.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Iterator

import numpy as np

from vista_core.episode import ArmTrack, CameraStream, Episode, seconds_to_ns
from vista_core.formats.base import FormatSpec, LoadResult, NotRepresentable, ReadOptions, failure
from vista_core.video import VideoFrames, write_video

NAME = "slam_csv"
COLUMNS = ("frame_idx", "timestamp", "state", "is_lost", "is_keyframe", "x", "y", "z", "q_x", "q_y", "q_z", "q_w")
TRACKING_OK_STATE = 2
VIDEO_NAME = "raw_video.mp4"


def detect(path: Path) -> bool:
    return path.is_file() and path.name.lower().endswith("camera_trajectory.csv")


def read(path: Path, episode_id: str, opts: ReadOptions) -> Iterator[LoadResult]:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = [h.strip() for h in next(reader)]
            missing = [c for c in COLUMNS if c not in header]
            if missing:
                yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name}: missing columns {missing}")
                return
            col = {c: header.index(c) for c in COLUMNS}
            rows = []
            for lineno, r in enumerate(reader, 2):
                if not r:
                    continue
                if len(r) != len(header):
                    raise ValueError(f"line {lineno}: {len(r)} fields, expected {len(header)}")
                rows.append([float(r[col[c]]) if r[col[c]].strip() not in ("", "nan", "NaN") else np.nan for c in COLUMNS])
    except Exception as exc:
        yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name}: {type(exc).__name__}: {exc}")
        return
    a = np.asarray(rows, dtype=np.float64).reshape(-1, len(COLUMNS))
    t_ns = seconds_to_ns(a[:, 1])
    tracking_ok = (a[:, 2] == TRACKING_OK_STATE) & (a[:, 3] == 0)
    arm = ArmTrack(t_ns=t_ns, position=a[:, 5:8], quat_xyzw=a[:, 8:12], tracking_ok=tracking_ok)
    cameras = {}
    video = path.parent / VIDEO_NAME
    if video.exists():
        cameras[f"{opts.single_arm}_wrist"] = CameraStream(frames=VideoFrames(video), t_ns=t_ns)
    yield Episode(episode_id=episode_id, source=str(path), format=NAME, arms={opts.single_arm: arm},
                  cameras=cameras, task=opts.task)


def write(episode: Episode, path: Path, *, fps: float = 59.94) -> Path:
    """Write a single-arm episode as ``<path>/camera_trajectory.csv`` (+ ``raw_video.mp4``)."""
    if len(episode.arms) != 1:
        raise NotRepresentable("camera_trajectory.csv holds one camera trajectory")
    (arm_name, arm), = episode.arms.items()
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    ok = arm.tracking_ok if arm.tracking_ok is not None else np.ones(arm.n_samples, bool)
    with open(path / "camera_trajectory.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for i, (t, p, q, good) in enumerate(zip(arm.t_ns, arm.position, arm.quat_xyzw, ok)):
            w.writerow([i, f"{t / 1e9:.9f}", TRACKING_OK_STATE if good else 3, 0, int(i % 10 == 0),
                        *(f"{v:.9g}" for v in p), *(f"{v:.9g}" for v in q)])
    cam = episode.cameras.get(f"{arm_name}_wrist")
    if cam is not None:
        write_video(path / VIDEO_NAME, cam.frames.read(range(cam.frames.count())), fps)
    return path / "camera_trajectory.csv"


FORMAT = FormatSpec(name=NAME, is_dir_format=False, detect=detect, read=read, carries_gripper=False,
                    extensions=("camera_trajectory.csv",))
