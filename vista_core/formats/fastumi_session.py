"""FastUMI Pro raw session folders (what the authors' reference tool reads).

Layout::

    session_<name>/
      <left*>/  and/or  <right*>/            any folder name starting with left / right
        Merged_Trajectory/merged_trajectory.txt   TUM: "t x y z qx qy qz qw" (s, m, xyzw)
        Clamp_Data/clamp_data_tum.txt             "t width" (s, width in mm, about 0-100)
        RGB_Images/video.mp4                      60 fps wrist video
        RGB_Images/timestamps.csv                 "frame_index,seq,header_stamp,aligned_stamp", one row per frame
      task.txt                                    optional: the task instruction (our convention)

As the FastUMI Pro recorder writes them: the TUM and clamp files have no header (lines starting
with ``#`` are skipped as comments), times in seconds with 9 decimals. The gripper has its own clock
(clamp timestamps); the video has its own (timestamps.csv): the column ``aligned_stamp`` (the frame
time mapped onto the SLAM clock, what the authors' converter uses), else ``header_stamp``,
``timestamp``/``time``/``t``, else the last column; its unit is inferred from the median frame
interval (s, ms, us or ns). Gripper widths are converted to metres. An empty or header-only
trajectory or clamp file is ``missing_stream``.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Iterator

import numpy as np

from vista_core.episode import ArmTrack, CameraStream, Episode, seconds_to_ns
from vista_core.formats.base import FormatSpec, LoadResult, NotRepresentable, ReadOptions, RowBuffer, failure
from vista_core.stats import median
from vista_core.video import VideoFrames, write_video

NAME = "fastumi_session"
TRAJ = Path("Merged_Trajectory/merged_trajectory.txt")
CLAMP = Path("Clamp_Data/clamp_data_tum.txt")
VIDEO = Path("RGB_Images/video.mp4")
VIDEO_TS = Path("RGB_Images/timestamps.csv")
TASK = Path("task.txt")


def arm_folders(path: Path) -> dict[str, Path]:
    """``{"left": folder, "right": folder}`` for the arm folders of a session (first match by name)."""
    out: dict[str, Path] = {}
    if not path.is_dir():
        return out
    for child in sorted(path.iterdir()):
        if not child.is_dir():
            continue
        low = child.name.lower()
        for arm in ("left", "right"):
            if low.startswith(arm) and arm not in out and (child / TRAJ).exists():
                out[arm] = child
    return out


def detect(path: Path) -> bool:
    return bool(arm_folders(path))


def _load_table(path: Path, ncols: int, max_rows: int) -> np.ndarray:
    rows = RowBuffer(ncols, max_rows, path.name)
    with open(path, "r", encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            parts = line.replace(",", " ").split()
            if len(parts) != ncols:
                raise ValueError(f"{path.name} line {lineno}: {len(parts)} columns, expected {ncols}")
            rows.add([float(p) for p in parts])
    return rows.array()


def _empty(path: Path) -> str:
    return "empty file" if path.stat().st_size == 0 else "header only"


def read_frame_timestamps(path: Path) -> np.ndarray:
    """timestamps.csv -> int64 ns (unit inferred from the median interval)."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].startswith("#")]
    if not rows:
        return np.zeros(0, np.int64)
    header = [c.strip().lower() for c in rows[0]]
    try:
        float(header[-1])
        body, col = rows, len(rows[0]) - 1
    except ValueError:
        body = rows[1:]
        col = next((header.index(n) for n in ("aligned_stamp", "header_stamp", "timestamp", "timestamps", "time", "t")
                    if n in header), len(header) - 1)
    vals = np.asarray([float(r[col]) for r in body], dtype=np.float64)
    if vals.size < 2:
        return seconds_to_ns(vals)
    dt = median(np.abs(np.diff(vals)))
    scale = 1.0 if dt < 1.0 else 1e-3 if dt < 1e3 else 1e-6 if dt < 1e6 else 1e-9
    return seconds_to_ns(vals * scale)


def read(path: Path, episode_id: str, opts: ReadOptions) -> Iterator[LoadResult]:
    folders = arm_folders(path)
    arms: dict[str, ArmTrack] = {}
    cameras: dict[str, CameraStream] = {}
    for arm_name, folder in folders.items():
        where = f"{folder.name}/"
        try:
            traj = _load_table(folder / TRAJ, 8, opts.max_samples)
        except Exception as exc:
            yield failure(episode_id, path, NAME, "unreadable_file", f"{where}{TRAJ}: {exc}")
            return
        if traj.shape[0] == 0:
            yield failure(episode_id, path, NAME, "missing_stream", f"{where}{TRAJ}: {_empty(folder / TRAJ)} (no pose samples)")
            return
        gripper = gripper_t = None
        if (folder / CLAMP).exists():
            try:
                clamp = _load_table(folder / CLAMP, 2, opts.max_samples)
            except Exception as exc:
                yield failure(episode_id, path, NAME, "unreadable_file", f"{where}{CLAMP}: {exc}")
                return
            if clamp.shape[0] == 0:
                yield failure(episode_id, path, NAME, "missing_stream", f"{where}{CLAMP}: {_empty(folder / CLAMP)} (no gripper samples)")
                return
            gripper_t, gripper = seconds_to_ns(clamp[:, 0]), clamp[:, 1] / 1000.0
        arms[arm_name] = ArmTrack(
            t_ns=seconds_to_ns(traj[:, 0]),
            position=traj[:, 1:4],
            quat_xyzw=traj[:, 4:8],
            gripper_width=gripper,
            gripper_t_ns=gripper_t,
        )
        if (folder / VIDEO).exists():
            try:
                ts = read_frame_timestamps(folder / VIDEO_TS) if (folder / VIDEO_TS).exists() else None
            except Exception as exc:
                yield failure(episode_id, path, NAME, "unreadable_file", f"{where}{VIDEO_TS}: {exc}")
                return
            if ts is None:
                yield failure(episode_id, path, NAME, "missing_stream", f"{where}{VIDEO_TS} missing (video without frame times)")
                return
            cameras[f"{arm_name}_wrist"] = CameraStream(frames=VideoFrames(folder / VIDEO), t_ns=ts)
    task_file = path / TASK
    task = task_file.read_text(encoding="utf-8").strip() if task_file.is_file() else opts.task
    yield Episode(episode_id=episode_id, source=str(path), format=NAME, arms=arms, cameras=cameras, task=task,
                  metadata={"arm_folders": {a: f.name for a, f in folders.items()}})


def write(episode: Episode, path: Path, *, fps: float = 60.0, folder_names: dict[str, str] | None = None) -> Path:
    """Write one episode as a session folder (gripper in mm, seconds with ns precision)."""
    path = Path(path)
    names = folder_names or {"left": "left_hand", "right": "right_hand"}
    path.mkdir(parents=True, exist_ok=True)
    if episode.task:
        (path / TASK).write_text(episode.task + "\n", encoding="utf-8")
    for arm_name in episode.arm_names:
        arm = episode.arms[arm_name]
        folder = path / names[arm_name]
        (folder / TRAJ).parent.mkdir(parents=True, exist_ok=True)
        n = arm.n_samples
        if arm.position.shape[0] != n or arm.quat_xyzw.shape[0] != n:
            raise NotRepresentable("TUM rows need equal-length time, position and orientation")
        with open(folder / TRAJ, "w") as fh:
            for t, p, q in zip(arm.t_ns, arm.position, arm.quat_xyzw):
                fh.write(f"{t / 1e9:.9f} {p[0]:.9g} {p[1]:.9g} {p[2]:.9g} {q[0]:.9g} {q[1]:.9g} {q[2]:.9g} {q[3]:.9g}\n")
        if arm.gripper_width is not None:
            (folder / CLAMP).parent.mkdir(parents=True, exist_ok=True)
            if arm.gripper_width.shape[0] != arm.gripper_t_ns.shape[0]:
                raise NotRepresentable("clamp rows need equal-length time and width")
            with open(folder / CLAMP, "w") as fh:
                for t, w in zip(arm.gripper_t_ns, arm.gripper_width):
                    fh.write(f"{t / 1e9:.9f} {w * 1000.0:.9g}\n")
        cam = episode.cameras.get(f"{arm_name}_wrist")
        if cam is not None:
            (folder / VIDEO).parent.mkdir(parents=True, exist_ok=True)
            frames = cam.frames.read(range(cam.frames.count()))
            write_video(folder / VIDEO, frames, fps)
            with open(folder / VIDEO_TS, "w") as fh:
                fh.write("frame_index,seq,header_stamp,aligned_stamp\n")
                for i, t in enumerate(cam.t_ns):
                    fh.write(f"{i},{i},{t / 1e9:.9f},{t / 1e9:.9f}\n")
    return path


FORMAT = FormatSpec(name=NAME, is_dir_format=True, detect=detect, read=read)
