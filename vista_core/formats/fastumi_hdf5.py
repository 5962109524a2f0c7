"""FastUMI HDF5 episodes (``episode_<k>.hdf5``), in both layouts seen in real data.

The layout is detected from the file's structure, not from one fixed key:

- **arm groups**: ``robot_0/`` (left) + ``robot_1/`` (right), as the FastUMI Pro converter writes;
  or ``left_hand/`` + ``right_hand/`` (any top-level group named ``left*`` / ``right*`` that holds a
  pose dataset), as public converters of real double-arm FastUMI data write; else a single arm at
  the root (attributed to ``ReadOptions.single_arm``).
- **pose**, per arm: ``observations/qpos`` or ``observations/state``, ``(T, 7)``
  ``[x, y, z, qx, qy, qz, qw]`` or ``(T, 8)`` with the gripper width appended. Metres, xyzw. A
  7-D file may carry the gripper in ``observations/gripper_width`` ``(T,)``. ``action`` (same
  layout) is not read.
- **images**, per arm: ``observations/images/<cam>``, either raw ``(T, H, W, 3)`` uint8 arrays
  (attribute ``color_order`` "bgr"/"rgb" when present, else ``ReadOptions.hdf5_bgr``, else by
  layout: BGR under ``robot_*`` or the root, as FastUMI's OpenCV recorders write, RGB under
  ``left_hand``/``right_hand``, as that converter stores them) or one JPEG/PNG per frame as variable-length uint8 (or zero-padded
  ``(T, L)`` uint8 rows), decoded with OpenCV's ``imdecode``.
- **time**: a ``timestamps`` dataset (s, or int ns), else an ``fps`` attribute, else
  ``ReadOptions.fps``, else the layout's default, with a reader note: 60 fps for
  ``left_hand``/``right_hand`` (the converter keeps FastUMI's native rate), 20 Hz for ``robot_*`` and
  root files (FastUMI's own converter and recorder default). Real converter output stores no time.

Hostile files: every dataset's declared size is checked against what the file stores before
anything is read (a 66 KB file declaring 10 million samples is ``unreadable_file`` at once), and no
episode may declare more than ``ReadOptions.max_samples`` samples.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from vista_core.episode import ArmTrack, CameraStream, Episode, seconds_to_ns, uniform_timestamps_ns
from vista_core.formats.base import FormatSpec, LoadResult, NotRepresentable, ReadOptions, check_fps, failure

NAME = "fastumi_hdf5"
_ROBOT_GROUPS = {"robot_0": "left", "robot_1": "right"}
_POSE_KEYS = ("observations/qpos", "observations/state")
_TIME_KEYS = ("timestamps", "observations/timestamps", "timestamp")
_FPS_ATTRS = ("fps", "frequency", "frame_rate", "control_freq")
#: rates assumed when a file stores no time (no timestamps dataset, no fps attribute, no --fps):
#: the left_hand/right_hand converter keeps FastUMI's native 60 fps; FastUMI's own converter and
#: recorder write robot_*/root files at 20 Hz by default (60 fps video, every third frame)
HANDS_FPS = 60.0
CONVERTER_FPS = 20.0


class _Bad(Exception):
    """A structural problem: ``code`` (pre-check reason) and a detail."""

    def __init__(self, code: str, detail: str):
        super().__init__(detail)
        self.code = code


class H5Frames:
    """Frames of one HDF5 image dataset; the file is opened per read (safe across processes).

    ``encoded``: each row holds one compressed image (JPEG/PNG bytes) instead of pixels.
    """

    def __init__(self, path: Path, dataset: str, *, bgr: bool, encoded: bool = False):
        self.path = Path(path)
        self.dataset = dataset
        self.bgr = bgr
        self.encoded = encoded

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
            if self.encoded:
                return np.stack([_decode(np.asarray(ds[i], dtype=np.uint8), i, self) for i in idx])
            out = np.stack([ds[i] for i in idx]).astype(np.uint8, copy=False)
        return out[..., ::-1].copy() if self.bgr else out

    def describe(self) -> str:
        return f"{self.path}:{self.dataset}"


def _decode(buf: np.ndarray, i: int, src: H5Frames) -> NDArray[np.uint8]:
    import cv2

    img = cv2.imdecode(buf.reshape(-1), cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        raise ValueError(f"frame {i} of {src.describe()} is not a decodable image ({buf.size} bytes)")
    return img[..., ::-1]  # imdecode gives BGR


def detect(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in (".hdf5", ".h5")


def _attr_fps(node) -> float | None:
    for n in _FPS_ATTRS:
        if n in node.attrs:
            raw = np.asarray(node.attrs[n]).reshape(-1)
            if raw.size != 1:
                raise _Bad("unreadable_file", f"attribute {n} holds {raw.size} values, expected one rate")
            try:
                return check_fps(raw[0].item(), f"attribute {n}")
            except ValueError as exc:
                raise _Bad("unreadable_file", str(exc)) from None
    return None


def _check_stored(ds, what: str) -> None:
    """Refuse a dataset that declares more data than the file stores (before reading it)."""
    if ds.size == 0:
        return
    if ds.chunks is not None:
        total = math.prod(math.ceil(s / c) for s, c in zip(ds.shape, ds.chunks))
        stored = ds.id.get_num_chunks()
        if stored < total:
            raise _Bad("unreadable_file", f"{what} declares shape {ds.shape} but the file stores {stored} of its "
                                          f"{total} chunks (truncated or forged size)")
    elif ds.dtype.kind != "O":
        nbytes, offset = ds.size * ds.dtype.itemsize, ds.id.get_offset()
        if ds.id.get_storage_size() < nbytes:
            raise _Bad("unreadable_file", f"{what} declares shape {ds.shape} but the file stores no data for it")
        if offset is not None and offset + nbytes > Path(ds.file.filename).stat().st_size:
            raise _Bad("unreadable_file", f"{what} declares shape {ds.shape}, past the end of the file (truncated)")


def _arm_groups(f) -> list[tuple[str, str]]:
    """``[(group path, arm name)]`` by structure: robot_0/1, left*/right* groups, or the root."""
    import h5py

    robots = [(g, arm) for g, arm in _ROBOT_GROUPS.items() if isinstance(f.get(g), h5py.Group)]
    if robots:
        return robots
    hands: dict[str, str] = {}
    for name in sorted(f.keys()):
        node = f[name]
        if not isinstance(node, h5py.Group) or not any(k in node for k in _POSE_KEYS):
            continue
        low = name.lower()
        for arm in ("left", "right"):
            if low.startswith(arm) and arm not in hands.values():
                hands[name] = arm
    return list(hands.items())


def _read_arm(f, prefix: str, path: Path, opts: ReadOptions, fps_default: float, bgr_default: bool, notes: list[str]):
    """-> (ArmTrack, {cam: H5Frames}, pose_dim, pose_key); raises :class:`_Bad`; appends to ``notes``."""
    g = f[prefix] if prefix else f
    loc = f"/{prefix}/" if prefix else "/"
    key = next((k for k in _POSE_KEYS if k in g), None)
    if key is None:
        raise _Bad("missing_stream", f"no {loc}observations/qpos or {loc}observations/state (pose stream)")
    ds = g[key]
    if ds.ndim != 2 or ds.shape[1] not in (7, 8) or not np.issubdtype(ds.dtype, np.number):
        raise _Bad("unreadable_file", f"{loc}{key} has shape {ds.shape} ({ds.dtype}), expected (T, 7) or (T, 8) numbers")
    if ds.shape[0] > opts.max_samples:
        raise _Bad("unreadable_file", f"{loc}{key} declares {ds.shape[0]} samples, more than the {opts.max_samples} "
                                      f"an episode may have")
    _check_stored(ds, f"{loc}{key}")
    qpos = np.asarray(ds[()], dtype=np.float64)
    n = qpos.shape[0]
    t_ns = None
    for tkey in _TIME_KEYS:
        node = g if tkey in g else (f if tkey in f else None)
        if node is None:
            continue
        tds = node[tkey]
        if tds.ndim > 2 or tds.size > 2 * max(n, 1) + 16:
            raise _Bad("unreadable_file", f"{tkey} has shape {tds.shape} for {n} pose samples")
        _check_stored(tds, tkey)
        raw = np.asarray(tds[()]).reshape(-1)
        t_ns = raw.astype(np.int64) if np.issubdtype(raw.dtype, np.integer) else seconds_to_ns(raw)
        break
    if t_ns is None:
        fps = _attr_fps(g) or _attr_fps(f) or opts.fps
        if fps is None:
            fps = fps_default
            notes.append(f"no timestamps dataset and no fps attribute: read at {fps:g} fps, the layout's default "
                         f"(pass --fps if it was converted at another rate)")
        t_ns = uniform_timestamps_ns(n, fps)
    gripper = None
    if qpos.shape[1] == 8:
        gripper = qpos[:, 7]
    elif "observations/gripper_width" in g:
        gds = g["observations/gripper_width"]
        if gds.size > 2 * max(n, 1) + 16:
            raise _Bad("unreadable_file", f"{loc}observations/gripper_width has shape {gds.shape} for {n} pose samples")
        _check_stored(gds, f"{loc}observations/gripper_width")
        gripper = np.asarray(gds[()], dtype=np.float64).reshape(-1)
    arm = ArmTrack(t_ns=t_ns, position=qpos[:, :3], quat_xyzw=qpos[:, 3:7], gripper_width=gripper)
    cams: dict[str, H5Frames] = {}
    images = g.get("observations/images")
    if images is not None:
        bgr = bgr_default if opts.hdf5_bgr is None else opts.hdf5_bgr
        order = str(g.attrs.get("color_order", f.attrs.get("color_order", "bgr" if bgr else "rgb"))).lower()
        for cam in sorted(images.keys()):
            ids = images[cam]
            where = f"{loc}observations/images/{cam}"
            if not hasattr(ids, "shape"):
                continue
            vlen = ids.dtype.kind == "O"
            padded = ids.ndim == 2 and ids.dtype == np.uint8
            if not (vlen or padded or (ids.ndim == 4 and ids.shape[-1] == 3)):
                raise _Bad("unreadable_file", f"{where} has shape {ids.shape} ({ids.dtype}); expected (T, H, W, 3) "
                                              f"pixels or one encoded image per row")
            _check_stored(ids, where)
            cams[cam] = H5Frames(path, f"{prefix + '/' if prefix else ''}observations/images/{cam}",
                                 bgr=(order == "bgr"), encoded=vlen or padded)
    return arm, cams, int(qpos.shape[1]), key


def _outside_references(f) -> list[str]:
    """Links and storage of ``f`` that reach outside the file: external links, virtual datasets,
    external raw storage (h5py would follow each)."""
    import h5py

    found: list[str] = []

    def visit(name: str, link) -> None:
        if isinstance(link, h5py.ExternalLink):
            found.append(f"/{name} is an external link to {link.filename}:{link.path}")
        elif isinstance(link, h5py.HardLink):
            obj = f.get(name)
            if isinstance(obj, h5py.Dataset) and (obj.is_virtual or obj.external):
                found.append(f"/{name} is a {'virtual dataset' if obj.is_virtual else 'dataset with external storage'}")

    f.visititems_links(visit)
    return found


def read(path: Path, episode_id: str, opts: ReadOptions) -> Iterator[LoadResult]:
    import h5py

    try:
        f = h5py.File(path, "r")
    except Exception as exc:
        yield failure(episode_id, path, NAME, "unreadable_file", f"{path.name} is not a readable HDF5 file: {exc}")
        return
    with f:
        outside = _outside_references(f)
        if outside:
            yield failure(episode_id, path, NAME, "unreadable_file",
                          f"{path.name}: {outside[0]}: data outside the file is not read (refused)")
            return
        groups = _arm_groups(f)
        layout = "robot_groups" if groups and groups[0][0] in _ROBOT_GROUPS else ("hand_groups" if groups else "root")
        if not groups:
            groups = [("", opts.single_arm)]
        arms: dict[str, ArmTrack] = {}
        cameras: dict[str, CameraStream] = {}
        pose_dim, pose_key = 0, ""
        notes: list[str] = []
        try:
            for prefix, arm_name in groups:
                hands = layout == "hand_groups"
                arm, cams, dim, pose_key = _read_arm(f, prefix, path, opts, HANDS_FPS if hands else CONVERTER_FPS, not hands, notes)
                arms[arm_name] = arm
                pose_dim = max(pose_dim, dim)
                for cam, frames in cams.items():
                    key = f"{arm_name}_wrist" if len(cams) == 1 else f"{arm_name}_{cam}"
                    cameras[key] = CameraStream(frames=frames, t_ns=arm.t_ns)
        except _Bad as bad:
            yield failure(episode_id, path, NAME, bad.code, f"{path.name}: {bad}")
            return
        task = f.attrs.get("task", f.attrs.get("language_instruction", opts.task))
        task = task.decode() if isinstance(task, bytes) else str(task)
        yield Episode(
            episode_id=episode_id,
            source=str(path),
            format=NAME,
            arms=arms,
            cameras=cameras,
            task=task,
            metadata={"qpos_dim": pose_dim, "layout": layout, "pose_key": pose_key, "reader_notes": list(dict.fromkeys(notes))},
        )


def write(episode: Episode, path: Path, *, qpos_dim: int | None = None, fps: float | None = None) -> Path:
    """Write one episode as FastUMI HDF5, ``robot_0``/``robot_1`` + ``qpos`` layout (images BGR,
    as FastUMI's OpenCV recorder does).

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
            qpos = _pose_rows(arm, qpos_dim)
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


def write_hands(episode: Episode, path: Path, *, fps: float = HANDS_FPS, jpeg_quality: int = 95) -> Path:
    """Write one episode in the double-arm converter layout: ``left_hand/`` and ``right_hand/``,
    each with ``observations/state`` (T, 8), ``action`` (same) and ``observations/images/wrist`` as
    one JPEG per frame (variable-length uint8, OpenCV-encoded from BGR). No timestamps: samples must
    be uniform at ``fps``; at FastUMI's native 60 fps the file has no attributes at all (as the
    converters write it), at any other rate an ``fps`` root attribute says it.
    """
    import cv2
    import h5py

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        if abs(fps - HANDS_FPS) > 1e-9:
            f.attrs["fps"] = float(fps)
        for arm_name in episode.arm_names:
            arm = episode.arms[arm_name]
            if not np.array_equal(arm.t_ns, uniform_timestamps_ns(arm.n_samples, fps, int(arm.t_ns[0]) if arm.n_samples else 0)):
                raise NotRepresentable("the left_hand/right_hand layout has no timestamps: samples must be uniform at fps")
            g = f.create_group(f"{arm_name}_hand")
            state = _pose_rows(arm, 8)
            g.create_dataset("observations/state", data=state)
            g.create_dataset("action", data=state)
            cam = episode.cameras.get(f"{arm_name}_wrist")
            if cam is not None:
                frames = cam.frames.read(range(cam.frames.count()))
                ds = g.create_dataset("observations/images/wrist", (len(frames),), dtype=h5py.vlen_dtype(np.uint8))
                for i, rgb in enumerate(frames):
                    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
                    if not ok:
                        raise ValueError(f"cannot JPEG-encode frame {i}")
                    ds[i] = buf.reshape(-1)
    return path


def _pose_rows(arm: ArmTrack, dim: int) -> np.ndarray:
    cols = [arm.position, arm.quat_xyzw]
    if dim == 8:
        if arm.gripper_width is None:
            raise NotRepresentable("8-D poses need a gripper stream")
        if arm.gripper_width.shape[0] != arm.n_samples or not arm.gripper_shares_pose_clock:
            raise NotRepresentable("8-D poses store the gripper on the pose rows; clocks differ")
        cols.append(arm.gripper_width[:, None])
    n = min(c.shape[0] for c in cols)
    if any(c.shape[0] != n for c in cols):
        raise NotRepresentable("pose columns of different lengths cannot share one dataset")
    return np.concatenate([c[:n] for c in cols], axis=1)


FORMAT = FormatSpec(name=NAME, is_dir_format=False, detect=detect, read=read, extensions=(".hdf5", ".h5"))
