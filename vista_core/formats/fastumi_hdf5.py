"""FastUMI HDF5 episodes (``episode_<k>.hdf5``).

Layout (single arm at the root; dual arm under ``robot_0/`` = left and ``robot_1/`` = right)::

    observations/qpos          (T, 7) [x, y, z, qx, qy, qz, qw]  or (T, 8) with gripper width appended
    observations/images/<cam>  (T, H, W, 3) uint8, BGR when written by OpenCV
    action                     same layout as qpos
    timestamps                 (T,) float seconds   -- optional; else the ``fps`` attribute or ReadOptions.fps

Positions in metres; the gripper column in metres. A 7-D file may carry the gripper in
``observations/gripper_width`` (T,) instead. Image color order: attribute ``color_order``
("bgr"/"rgb") when present, else ``ReadOptions.hdf5_bgr``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from vista_core.episode import ArmTrack, CameraStream, Episode, seconds_to_ns, uniform_timestamps_ns
from vista_core.formats.base import FormatSpec, LoadResult, NotRepresentable, ReadOptions, failure

NAME = "fastumi_hdf5"
_ARM_GROUPS = {"robot_0": "left", "robot_1": "right"}
_TIME_KEYS = ("timestamps", "observations/timestamps", "timestamp")
_FPS_ATTRS = ("fps", "frequency", "frame_rate", "control_freq")


class H5Frames:
    """Frames of one HDF5 image dataset; the file is opened per read (safe across processes)."""

    def __init__(self, path: Path, dataset: str, *, bgr: bool):
        self.path = Path(path)
        self.dataset = dataset
        self.bgr = bgr

    def count(self) -> int:
        import h5py

        with h5py.File(self.path, "r") as f:
            return int(f[self.dataset].shape[0])

    def read(self, indices: Sequence[int]) -> NDArray[np.uint8]:
        import h5py

        idx = [int(i) for i in indices]
        with h5py.File(self.path, "r") as f:
            ds = f[self.dataset]
            n = ds.shape[0]
            for i in idx:
                if not 0 <= i < n:
                    raise IndexError(f"frame {i} out of range [0, {n}) in {self.describe()}")
            out = np.stack([ds[i] for i in idx]).astype(np.uint8, copy=False)
        return out[..., ::-1].copy() if self.bgr else out

    def describe(self) -> str:
        return f"{self.path}:{self.dataset}"


def detect(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in (".hdf5", ".h5")


def _attr(node, names) -> float | None:
    for n in names:
        if n in node.attrs:
            return float(np.asarray(node.attrs[n]).reshape(-1)[0])
    return None


def _read_arm(f, prefix: str, path: Path, opts: ReadOptions, fps_root: float | None):
    """-> (ArmTrack, {cam: H5Frames}, qpos_dim) or (None, (code, detail), 0)."""
    g = f[prefix] if prefix else f
    loc = f"/{prefix}/" if prefix else "/"
    if "observations/qpos" not in g:
        return None, ("missing_stream", f"{path.name}: no {loc}observations/qpos (pose stream)"), 0
    qpos = np.asarray(g["observations/qpos"][()], dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] not in (7, 8):
        return None, ("unreadable_file", f"{path.name}: {loc}observations/qpos has shape {qpos.shape}, expected (T, 7) or (T, 8)"), 0
    t_ns = None
    for key in _TIME_KEYS:
        node = g if key in g else (f if key in f else None)
        if node is not None:
            raw = np.asarray(node[key][()]).reshape(-1)
            t_ns = raw.astype(np.int64) if np.issubdtype(raw.dtype, np.integer) else seconds_to_ns(raw)
            break
    if t_ns is None:
        fps = _attr(g, _FPS_ATTRS) or fps_root or opts.fps
        if fps is None:
            return None, ("missing_stream", f"{path.name}: no timestamps dataset and no fps attribute; pass --fps"), 0
        t_ns = uniform_timestamps_ns(qpos.shape[0], fps)
    if qpos.shape[1] == 8:
        gripper = qpos[:, 7]
    elif "observations/gripper_width" in g:
        gripper = np.asarray(g["observations/gripper_width"][()], dtype=np.float64).reshape(-1)
    else:
        gripper = None
    arm = ArmTrack(t_ns=t_ns, position=qpos[:, :3], quat_xyzw=qpos[:, 3:7], gripper_width=gripper)
    cams: dict[str, H5Frames] = {}
    if "observations/images" in g:
        order = str(g.attrs.get("color_order", f.attrs.get("color_order", "bgr" if opts.hdf5_bgr else "rgb"))).lower()
        for cam in sorted(g["observations/images"].keys()):
            ds = f"{prefix + '/' if prefix else ''}observations/images/{cam}"
            cams[cam] = H5Frames(path, ds, bgr=(order == "bgr"))
    return arm, cams, int(qpos.shape[1])


def read(path: Path, episode_id: str, opts: ReadOptions) -> Iterator[LoadResult]:
    import h5py

    try:
        f = h5py.File(path, "r")
    except Exception as exc:
        yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name} is not a readable HDF5 file: {exc}")
        return
    with f:
        groups = [(g, arm) for g, arm in _ARM_GROUPS.items() if g in f]
        if not groups:
            groups = [("", opts.single_arm)]
        fps_root = _attr(f, _FPS_ATTRS)
        arms: dict[str, ArmTrack] = {}
        cameras: dict[str, CameraStream] = {}
        qpos_dim = 0
        for prefix, arm_name in groups:
            arm, cams, dim = _read_arm(f, prefix, path, opts, fps_root)
            if arm is None:
                code, detail = cams
                yield failure(episode_id, path, NAME, code, detail)
                return
            arms[arm_name] = arm
            qpos_dim = max(qpos_dim, dim)
            for cam, frames in cams.items():
                key = f"{arm_name}_wrist" if len(cams) == 1 else f"{arm_name}_{cam}"
                cameras[key] = CameraStream(frames=frames, t_ns=arm.t_ns)
        task = f.attrs.get("task", f.attrs.get("language_instruction", opts.task))
        task = task.decode() if isinstance(task, bytes) else str(task)
        yield Episode(
            episode_id=episode_id,
            source=str(path),
            format=NAME,
            arms=arms,
            cameras=cameras,
            task=task,
            metadata={"qpos_dim": qpos_dim},
        )


def write(episode: Episode, path: Path, *, qpos_dim: int | None = None, fps: float | None = None) -> Path:
    """Write one episode as FastUMI HDF5 (images BGR, as FastUMI's OpenCV recorder does).

    ``qpos_dim`` 8 appends the gripper to qpos; 7 stores pose only (default: 8 when every arm
    has a gripper on its pose clock, else 7).
    """
    import h5py

    if qpos_dim is None:
        qpos_dim = 8 if all(a.gripper_width is not None and a.gripper_shares_pose_clock for a in episode.arms.values()) else 7
    if qpos_dim not in (7, 8):
        raise ValueError("qpos_dim must be 7 or 8")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    dual = len(episode.arms) == 2
    with h5py.File(path, "w") as f:
        f.attrs["color_order"] = "bgr"
        f.attrs["task"] = episode.task
        if fps:
            f.attrs["fps"] = float(fps)
        for arm_name in episode.arm_names:
            arm = episode.arms[arm_name]
            g = f.create_group("robot_0" if arm_name == "left" else "robot_1") if dual else f
            cols = [arm.position, arm.quat_xyzw]
            if qpos_dim == 8:
                if arm.gripper_width is None:
                    raise NotRepresentable("8-D qpos needs a gripper stream")
                if arm.gripper_width.shape[0] != arm.n_samples or not arm.gripper_shares_pose_clock:
                    raise NotRepresentable("8-D qpos stores the gripper on the pose rows; clocks differ")
                cols.append(arm.gripper_width[:, None])
            n = min(c.shape[0] for c in cols)
            if any(c.shape[0] != n for c in cols):
                raise NotRepresentable("qpos columns of different lengths cannot share one dataset")
            qpos = np.concatenate([c[:n] for c in cols], axis=1)
            g.create_dataset("observations/qpos", data=qpos)
            g.create_dataset("action", data=qpos)
            g.create_dataset("timestamps", data=arm.t_ns.astype(np.float64) / 1e9)
            if qpos_dim == 7 and arm.gripper_width is not None:
                g.create_dataset("observations/gripper_width", data=arm.gripper_width)
            cam = episode.cameras.get(f"{arm_name}_wrist")
            if cam is not None:
                frames = cam.frames.read(range(cam.frames.count()))
                g.create_dataset(
                    "observations/images/front",
                    data=frames[..., ::-1],
                    chunks=(1, *frames.shape[1:]),
                    compression="gzip",
                    compression_opts=1,
                )
    return path


FORMAT = FormatSpec(name=NAME, is_dir_format=False, detect=detect, read=read, extensions=(".hdf5", ".h5"))
