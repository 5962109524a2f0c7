"""LeRobot datasets, codebase v2.1 (one parquet per episode) and v3.0 (many episodes per file).

UMI convention: ``observation.state`` (and ``action``) are 16-D
``[l_xyz, l_qxyzw, l_grip, r_xyz, r_qxyzw, r_grip]`` for dual arm, or 8-D ``[xyz, qxyzw, grip]``
for one arm (the arm is named by the feature's ``names`` -- ``l_*``/``left*`` or ``r_*``/``right*``
-- else :data:`~vista_core.formats.base.SINGLE_ARM_DEFAULT`). Positions m, gripper m, quaternions
xyzw. Wrist images ``observation.images.left_wrist`` / ``right_wrist`` (video or image features).
Frame times come from the ``timestamp`` column (s); the rate is ``fps`` in ``meta/info.json``
(never assumed). v3.0 videos hold many episodes: an episode's frames are those in
``[videos/<key>/from_timestamp, to_timestamp)``.

Reading uses pyarrow only (no torch import); data files are read one at a time, only the needed
columns. Writing v3.0 goes through lerobot's own ``LeRobotDataset`` API so the output is exactly
what lerobot produces; v2.1 (which lerobot 0.4 no longer writes) is written here.
"""

from __future__ import annotations

import json
import os
import sys
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from vista_core.episode import ArmTrack, CameraStream, Episode, seconds_to_ns
from vista_core.formats.base import FormatSpec, LoadResult, NotRepresentable, ReadOptions, failure
from vista_core.video import VideoFrames, write_video

NAME = "lerobot"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
IMAGE_PREFIX = "observation.images."
STATE_NAMES_16 = [f"{s}_{c}" for s in ("l", "r") for c in ("x", "y", "z", "qx", "qy", "qz", "qw", "gripper")]


def detect(path: Path) -> bool:
    return path.is_dir() and (path / "meta" / "info.json").is_file()


def _arm_from_names(names: Any, default: str) -> str:
    flat: list[str] = []
    if isinstance(names, dict):
        for v in names.values():
            flat += [str(x) for x in (v if isinstance(v, list) else [v])]
    elif isinstance(names, list):
        flat = [str(x) for x in names]
    low = [n.lower() for n in flat]
    if low and all(n.startswith(("l_", "left")) for n in low):
        return "left"
    if low and all(n.startswith(("r_", "right")) for n in low):
        return "right"
    return default


def _tracks_from_state(state: np.ndarray, t_ns: np.ndarray, single_arm: str) -> dict[str, ArmTrack]:
    def track(block: np.ndarray) -> ArmTrack:
        return ArmTrack(t_ns=t_ns, position=block[:, 0:3], quat_xyzw=block[:, 3:7], gripper_width=block[:, 7])

    if state.shape[1] == 16:
        return {"left": track(state[:, :8]), "right": track(state[:, 8:])}
    return {single_arm: track(state)}


class ParquetImageFrames:
    """Frames stored inline in a parquet column (LeRobot ``image`` features: PNG/JPEG bytes)."""

    def __init__(self, path: Path, column: str, row_start: int, row_stop: int):
        self.path, self.column, self.row_start, self.row_stop = Path(path), column, row_start, row_stop

    def count(self) -> int:
        return self.row_stop - self.row_start

    def read(self, indices: Sequence[int]) -> np.ndarray:
        import cv2
        import pyarrow.parquet as pq

        col = pq.read_table(self.path, columns=[self.column]).column(self.column)
        out = []
        for i in indices:
            if not 0 <= int(i) < self.count():
                raise IndexError(f"frame {i} out of range in {self.describe()}")
            cell = col[self.row_start + int(i)].as_py()
            raw = cell["bytes"] if isinstance(cell, dict) else cell
            img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"undecodable image at row {self.row_start + int(i)} of {self.path}")
            out.append(img[..., ::-1])
        return np.stack(out)

    def describe(self) -> str:
        return f"{self.path}:{self.column}[{self.row_start}:{self.row_stop}]"


def _episodes_v3(root: Path) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq

    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    rows: list[dict[str, Any]] = []
    for f in files:
        schema = pq.read_schema(f)
        cols = [c for c in schema.names if not c.startswith("stats/")]
        rows += pq.read_table(f, columns=cols).to_pylist()
    return sorted(rows, key=lambda r: r["episode_index"])


def _episodes_v21(root: Path) -> list[dict[str, Any]]:
    with open(root / "meta" / "episodes.jsonl") as fh:
        return sorted((json.loads(line) for line in fh if line.strip()), key=lambda r: r["episode_index"])


def read(path: Path, episode_id: str, opts: ReadOptions) -> Iterator[LoadResult]:
    import pyarrow.parquet as pq

    try:
        info = json.loads((path / "meta" / "info.json").read_text())
        version = str(info.get("codebase_version", ""))
        fps = float(info["fps"])
        features = info["features"]
        v3 = version.startswith("v3")
        episodes = _episodes_v3(path) if v3 else _episodes_v21(path)
    except Exception as exc:
        yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name}: bad LeRobot metadata: {type(exc).__name__}: {exc}")
        return
    if STATE_KEY not in features:
        yield failure(episode_id, path, NAME, "missing_stream", f"{path.name}: no '{STATE_KEY}' feature")
        return
    dim = int(features[STATE_KEY]["shape"][0])
    if dim not in (8, 16):
        yield failure(episode_id, path, NAME, "unreadable_file",
                      f"{path.name}: '{STATE_KEY}' is {dim}-D; the UMI convention is 16-D (dual arm) or 8-D (one arm)")
        return
    single_arm = _arm_from_names(features[STATE_KEY].get("names"), opts.single_arm)
    video_keys = [k for k, f in features.items() if f.get("dtype") == "video" and k.startswith(IMAGE_PREFIX)]
    image_keys = [k for k, f in features.items() if f.get("dtype") == "image" and k.startswith(IMAGE_PREFIX)]
    chunks_size = int(info.get("chunks_size", 1000))
    tasks_by_index = _tasks_v21(path) if not v3 else {}

    by_file: dict[Path, list[dict[str, Any]]] = defaultdict(list)
    for ep in episodes:
        idx = int(ep["episode_index"])
        if v3:
            f = path / info["data_path"].format(chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"])
        else:
            f = path / info["data_path"].format(episode_chunk=idx // chunks_size, episode_index=idx)
        by_file[f].append(ep)

    for data_file, eps in by_file.items():
        try:
            table = pq.read_table(data_file, columns=["episode_index", "timestamp", STATE_KEY])
            ep_col = table.column("episode_index").to_numpy()
            ts_col = table.column("timestamp").to_numpy().astype(np.float64)
            state_col = np.asarray(table.column(STATE_KEY).to_pylist(), dtype=np.float64).reshape(-1, dim)
        except Exception as exc:
            for ep in eps:
                yield failure(f"{episode_id}#{int(ep['episode_index']):06d}", path, NAME, "unreadable_file",
                              f"{data_file.relative_to(path)}: {type(exc).__name__}: {exc}")
            continue
        for ep in eps:
            idx = int(ep["episode_index"])
            eid = f"{episode_id}#{idx:06d}"
            try:
                rows = np.flatnonzero(ep_col == idx)
                t_s = ts_col[rows]
                t_ns = seconds_to_ns(t_s)
                arms = _tracks_from_state(state_col[rows], t_ns, single_arm)
                cameras: dict[str, CameraStream] = {}
                for key in video_keys:
                    cam = key[len(IMAGE_PREFIX):]
                    if v3:
                        vf = path / info["video_path"].format(video_key=key, chunk_index=ep[f"videos/{key}/chunk_index"],
                                                              file_index=ep[f"videos/{key}/file_index"])
                        frames = VideoFrames(vf, start_s=float(ep[f"videos/{key}/from_timestamp"]),
                                             stop_s=float(ep[f"videos/{key}/to_timestamp"]))
                    else:
                        vf = path / info["video_path"].format(episode_chunk=idx // chunks_size, video_key=key, episode_index=idx)
                        frames = VideoFrames(vf)
                    cameras[cam] = CameraStream(frames=frames, t_ns=t_ns)
                for key in image_keys:
                    lo = int(rows[0]) if rows.size else 0
                    cameras[key[len(IMAGE_PREFIX):]] = CameraStream(
                        frames=ParquetImageFrames(data_file, key, lo, lo + int(rows.size)), t_ns=t_ns)
                tasks = ep.get("tasks") or tasks_by_index.get(idx, [])
                yield Episode(episode_id=eid, source=str(path), format=NAME, arms=arms, cameras=cameras,
                              task=str(tasks[0]) if tasks else "",
                              metadata={"codebase_version": version, "fps": fps, "episode_index": idx})
            except Exception as exc:
                yield failure(eid, path, NAME, "unreadable_file", f"episode {idx}: {type(exc).__name__}: {exc}")


def _tasks_v21(root: Path) -> dict[int, list[str]]:
    out: dict[int, list[str]] = {}
    p = root / "meta" / "episodes.jsonl"
    if p.exists():
        for ep in _episodes_v21(root):
            out[int(ep["episode_index"])] = list(ep.get("tasks", []))
    return out


# --------------------------------------------------------------------------------- writing


def state_matrix(episode: Episode) -> np.ndarray:
    """Episode -> ``(N, 16)`` (dual) or ``(N, 8)`` (single) state rows on the shared pose clock."""
    names = episode.arm_names
    ref = episode.arms[names[0]].t_ns
    blocks = []
    for name in names:
        arm = episode.arms[name]
        if arm.gripper_width is None:
            raise NotRepresentable("the UMI LeRobot convention needs a gripper per arm")
        if not (np.array_equal(arm.t_ns, ref) and arm.gripper_shares_pose_clock):
            raise NotRepresentable("LeRobot rows need every stream on one clock")
        n = arm.n_samples
        if arm.position.shape[0] != n or arm.quat_xyzw.shape[0] != n or arm.gripper_width.shape[0] != n:
            raise NotRepresentable("LeRobot rows need equal-length streams")
        blocks.append(np.concatenate([arm.position, arm.quat_xyzw, arm.gripper_width[:, None]], axis=1))
    return np.concatenate(blocks, axis=1)


def _features(episode: Episode, shape: tuple[int, int, int] | None, fps: int, codec: str) -> dict[str, Any]:
    names = episode.arm_names
    dim = 8 * len(names)
    state_names = STATE_NAMES_16 if dim == 16 else [n for n in STATE_NAMES_16 if n.startswith(names[0][0] + "_")]
    feats: dict[str, Any] = {
        STATE_KEY: {"dtype": "float32", "shape": (dim,), "names": state_names},
        ACTION_KEY: {"dtype": "float32", "shape": (dim,), "names": state_names},
    }
    if shape is not None:
        for arm in names:
            feats[f"{IMAGE_PREFIX}{arm}_wrist"] = {
                "dtype": "video", "shape": tuple(shape), "names": ["height", "width", "channels"],
                "info": {"video.fps": fps, "video.height": shape[0], "video.width": shape[1], "video.codec": codec,
                         "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "has_audio": False},
            }
    return feats


def _frame_shape(episode: Episode) -> tuple[int, int, int] | None:
    for cam in episode.cameras.values():
        if cam.frames.count():
            return tuple(int(s) for s in cam.frames.read([0]).shape[1:])  # type: ignore[return-value]
    return None


def write_v21(episodes: Sequence[Episode], root: Path, *, fps: int) -> Path:
    """Write LeRobot codebase v2.1: per-episode parquet + per-episode mp4 per camera."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    if not episodes:
        raise ValueError("no episodes to write")
    shape = _frame_shape(episodes[0])
    feats = json.loads(json.dumps(_features(episodes[0], shape, fps, "h264")))  # tuples -> JSON lists
    feats.update({k: {"dtype": d, "shape": [1], "names": None} for k, d in
                  (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"), ("index", "int64"), ("task_index", "int64"))})
    tasks: dict[str, int] = {}
    ep_lines, index, n_videos = [], 0, 0
    for e, ep in enumerate(episodes):
        state = state_matrix(ep).astype(np.float32)
        n = state.shape[0]
        task_index = tasks.setdefault(ep.task, len(tasks))
        t_s = (ep.arms[ep.arm_names[0]].t_ns / 1e9).astype(np.float32)
        table = pa.table({
            STATE_KEY: pa.array(list(state), type=pa.list_(pa.float32())),
            ACTION_KEY: pa.array(list(state), type=pa.list_(pa.float32())),
            "timestamp": pa.array(t_s, pa.float32()),
            "frame_index": pa.array(np.arange(n), pa.int64()),
            "episode_index": pa.array(np.full(n, e), pa.int64()),
            "index": pa.array(np.arange(index, index + n), pa.int64()),
            "task_index": pa.array(np.full(n, task_index), pa.int64()),
        })
        f = root / f"data/chunk-{e // 1000:03d}/episode_{e:06d}.parquet"
        f.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, f)
        for arm in ep.arm_names:
            cam = ep.cameras.get(f"{arm}_wrist")
            if cam is None:
                continue
            key = f"{IMAGE_PREFIX}{arm}_wrist"
            write_video(root / f"videos/chunk-{e // 1000:03d}/{key}/episode_{e:06d}.mp4",
                        cam.frames.read(range(cam.frames.count())), fps)
            n_videos += 1
        ep_lines.append({"episode_index": e, "tasks": [ep.task], "length": n})
        index += n
    meta = root / "meta"
    meta.mkdir(parents=True, exist_ok=True)
    info = {
        "codebase_version": "v2.1", "robot_type": "umi", "total_episodes": len(episodes), "total_frames": index,
        "total_tasks": len(tasks), "total_videos": n_videos, "total_chunks": 1 + (len(episodes) - 1) // 1000,
        "chunks_size": 1000, "fps": fps, "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4" if shape else None,
        "features": feats,
    }
    (meta / "info.json").write_text(json.dumps(info, indent=2))
    (meta / "episodes.jsonl").write_text("".join(json.dumps(line) + "\n" for line in ep_lines))
    (meta / "tasks.jsonl").write_text("".join(json.dumps({"task_index": i, "task": t}) + "\n" for t, i in tasks.items()))
    return root


def write_v30(episodes: Sequence[Episode], root: Path, *, fps: int, repo_id: str = "vista/synthetic", vcodec: str = "h264") -> Path:
    """Write LeRobot codebase v3.0 through lerobot's ``LeRobotDataset.create`` / ``add_frame`` API.

    Frame times are ``frame_index / fps`` (lerobot's own rule), so episodes must be sampled
    uniformly at ``fps``.
    """
    from datasets.utils.logging import disable_progress_bar
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from vista_core.episode import uniform_timestamps_ns

    disable_progress_bar()

    root = Path(root)
    if not episodes:
        raise ValueError("no episodes to write")
    shape = _frame_shape(episodes[0])
    ds = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=_features(episodes[0], shape, fps, vcodec),
                               root=root, robot_type="umi", use_videos=True, vcodec=vcodec)
    try:
        for ep in episodes:
            state = state_matrix(ep).astype(np.float32)
            t = ep.arms[ep.arm_names[0]].t_ns
            if not np.array_equal(t, uniform_timestamps_ns(len(t), fps, int(t[0]) if len(t) else 0)):
                raise NotRepresentable("lerobot v3 writes frame_index / fps as the time: samples must be uniform")
            frames = {}
            for arm in ep.arm_names:
                cam = ep.cameras.get(f"{arm}_wrist")
                if cam is None or cam.frames.count() != state.shape[0]:
                    raise NotRepresentable("lerobot v3 frames need one image per camera per row")
                frames[arm] = cam.frames.read(range(state.shape[0]))
            for i in range(state.shape[0]):
                frame = {STATE_KEY: state[i], ACTION_KEY: state[i], "task": ep.task}
                for arm, imgs in frames.items():
                    frame[f"{IMAGE_PREFIX}{arm}_wrist"] = imgs[i]
                ds.add_frame(frame)
            with _native_stderr_silenced():  # the encoder prints its statistics through FFmpeg's own log
                ds.save_episode()
    finally:
        ds.finalize()
    return root


@contextmanager
def _native_stderr_silenced():
    """Point file descriptor 2 at /dev/null for the duration (Python exceptions still propagate)."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


FORMAT = FormatSpec(name=NAME, is_dir_format=True, detect=detect, read=read)
