"""LeRobot datasets, codebase v2.0/v2.1 (one parquet per episode) and v3.0 (many episodes per file).

``observation.state`` layouts (:data:`STATE_LAYOUTS`; ``--state-layout`` names one explicitly):

- ``quat16`` / ``quat8``: ``[l_xyz, l_qxyzw, l_grip, r_xyz, r_qxyzw, r_grip]`` or one arm's
  ``[xyz, qxyzw, grip]`` -- our convention and FastUMI's exporters;
- ``rotvec7`` / ``rotvec14``: datasets converted from UMI's zarr by community tools
  (``robot0_eef_pos`` 3, ``robot0_eef_rot_axis_angle`` 3, ``robot0_gripper_width`` 1, then robot1 for
  two grippers; robot0 is the right gripper), cameras ``observation.images.camera0_rgb`` /
  ``camera1_rgb`` (camera j is robot j's wrist) or v2.0's single ``observation.image``.

The layout comes from the feature's ``names`` in ``meta/info.json`` when they name components
(``x y z qx qy qz qw gripper``, ``rx ry rz``, arm prefixes ``l_``/``r_``, ``left_``/``right_``,
``robot0_``/``robot1_`` as UMI numbers them, ``robot_0_``/``robot_1_`` as FastUMI does, or suffixes
``_l``/``_r``), else from the width (16, 8, 14, 7). Names that name no known layout, or an unknown
width, are ``unreadable_file`` with the reason -- never a silent misreading. Positions m, gripper
m, quaternions xyzw, rotation vectors rad.
Frame times come from the ``timestamp`` column (s); the rate is ``fps`` in ``meta/info.json``
(never assumed). v3.0 videos hold many episodes: an episode's frames are those in
``[videos/<key>/from_timestamp, to_timestamp)``.

Reading uses pyarrow only (no torch import); data files are read one at a time, only the needed
columns. Writing v3.0 goes through lerobot's own ``LeRobotDataset`` API so the output is exactly
what lerobot produces; v2.1 (which lerobot no longer writes since 0.4) is written here.
"""

from __future__ import annotations

import json
import os
import re
import sys
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from vista_core.episode import ArmTrack, CameraStream, Episode, seconds_to_ns
from vista_core.formats.base import FormatSpec, LoadResult, NotRepresentable, ReadOptions, check_fps, failure
from vista_core.video import VideoFrames, write_video

NAME = "lerobot"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
IMAGE_PREFIX = "observation.images."
STATE_NAMES_16 = [f"{s}_{c}" for s in ("l", "r") for c in ("x", "y", "z", "qx", "qy", "qz", "qw", "gripper")]


def detect(path: Path) -> bool:
    return path.is_dir() and (path / "meta" / "info.json").is_file()


#: ``--state-layout`` names: how an ``observation.state`` row maps to arms (width, arms in order)
STATE_LAYOUTS: dict[str, tuple[int, tuple[str | None, ...], str]] = {
    "quat16": (16, ("left", "right"), "quat"),    # [l_xyz, l_qxyzw, l_grip, r_xyz, r_qxyzw, r_grip] (ours, FastUMI)
    "quat8": (8, (None,), "quat"),                # [xyz, qxyzw, grip]
    "rotvec14": (14, ("right", "left"), "rotvec"),  # UMI ports: [robot0 (right), robot1 (left)] x [xyz, axis-angle, grip]
    "rotvec7": (7, (None,), "rotvec"),            # UMI ports: robot0_eef_pos, robot0_eef_rot_axis_angle, robot0_gripper_width
}
_WIDTH_LAYOUT = {w: name for name, (w, _, _) in STATE_LAYOUTS.items()}

# arm tokens in feature names: UMI's robot0 is the right gripper, FastUMI's robot_0 the left
_ARM_PREFIX = (("left_", "left"), ("l_", "left"), ("right_", "right"), ("r_", "right"),
               ("robot0_", "right"), ("robot1_", "left"), ("robot_0_", "left"), ("robot_1_", "right"))
_ARM_SUFFIX = (("_left", "left"), ("_l", "left"), ("_right", "right"), ("_r", "right"))
_COMPONENTS = {
    **{k: ("pos", i) for i, ks in enumerate((("x", "pos_x", "eef_pos_x", "eef_pos_0", "pos_0", "tx"),
                                           ("y", "pos_y", "eef_pos_y", "eef_pos_1", "pos_1", "ty"),
                                           ("z", "pos_z", "eef_pos_z", "eef_pos_2", "pos_2", "tz"))) for k in ks},
    **{k: ("quat", i) for i, ks in enumerate((("qx", "quat_x", "q_x"), ("qy", "quat_y", "q_y"),
                                            ("qz", "quat_z", "q_z"), ("qw", "quat_w", "q_w"))) for k in ks},
    **{k: ("rotvec", i) for i, ks in enumerate((("rx", "rot_x", "eef_rot_axis_angle_x", "eef_rot_axis_angle_0", "axis_angle_x", "rotvec_x"),
                                              ("ry", "rot_y", "eef_rot_axis_angle_y", "eef_rot_axis_angle_1", "axis_angle_y", "rotvec_y"),
                                              ("rz", "rot_z", "eef_rot_axis_angle_z", "eef_rot_axis_angle_2", "axis_angle_z", "rotvec_z"))) for k in ks},
    **{k: ("gripper", 0) for k in ("gripper", "grip", "gripper_width", "eef_gripper_width", "width", "clamp", "gripper_pos")},
}
_GENERIC_NAME = re.compile(r"^(motor|joint|dim|axis|state|value|v)?[_.]?\d+$")


class StateLayoutError(ValueError):
    """An ``observation.state`` whose layout is unknown: a reason, never a silent misreading."""


@dataclass(frozen=True)
class StateLayout:
    """Column indices per arm: ``pos`` (3), ``rot`` (4 quaternion xyzw or 3 rotation vector), ``gripper``."""

    name: str
    arms: dict[str, dict[str, Any]]  # arm -> {"pos": [i,j,k], "rot": [...], "kind": "quat"|"rotvec", "gripper": i}

    def tracks(self, state: np.ndarray, t_ns: np.ndarray) -> dict[str, ArmTrack]:
        from vista_core.rotations import rotvec_to_quat

        out = {}
        for arm, cols in self.arms.items():
            rot = state[:, cols["rot"]]
            quat = rotvec_to_quat(rot) if cols["kind"] == "rotvec" else rot
            grip = state[:, cols["gripper"]] if cols["gripper"] is not None else None
            out[arm] = ArmTrack(t_ns=t_ns, position=state[:, cols["pos"]], quat_xyzw=quat, gripper_width=grip)
        return out


def _flat_names(names: Any) -> list[str] | None:
    """A feature's ``names`` as one flat list (lerobot writes a list, a dict of lists, or a list of lists)."""
    if names is None:
        return None
    out: list[str] = []

    def walk(x: Any) -> None:
        if isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, (list, tuple)):
            for v in x:
                walk(v)
        elif x is not None:
            out.append(str(x))

    walk(names)
    return out or None


def _split_arm(name: str) -> tuple[str | None, str]:
    low = name.strip().lower().replace(".", "_").replace("-", "_")
    for token, arm in _ARM_PREFIX:
        if low.startswith(token):
            return arm, low[len(token):]
    for token, arm in _ARM_SUFFIX:
        if low.endswith(token) and low[: -len(token)] in _COMPONENTS:
            return arm, low[: -len(token)]
    return None, low


def layout_from_names(names: list[str], single_arm: str) -> StateLayout | None:
    """The layout the feature names spell out; None when the names are generic (``motor_0``...).
    Raises :class:`StateLayoutError` for informative names that match no layout."""
    if all(_GENERIC_NAME.match(n.strip().lower()) for n in names):
        return None
    arms: dict[str, dict[str, Any]] = {}
    unknown = []
    for i, n in enumerate(names):
        arm, rest = _split_arm(n)
        comp = _COMPONENTS.get(rest)
        if comp is None:
            unknown.append(n)
            continue
        slot = arms.setdefault(arm or "", {"pos": {}, "quat": {}, "rotvec": {}, "gripper": {}})
        if comp[1] in slot[comp[0]]:
            raise StateLayoutError(f"feature name {n!r} repeats a component")
        slot[comp[0]][comp[1]] = i
    if unknown:
        raise StateLayoutError(f"names {unknown[:4]} are no pose component (x y z, qx qy qz qw, rx ry rz, gripper)")
    if "" in arms and len(arms) > 1:
        raise StateLayoutError("some names say their arm and some do not")
    out: dict[str, dict[str, Any]] = {}
    for arm, slot in arms.items():
        kind = "quat" if len(slot["quat"]) == 4 and not slot["rotvec"] else "rotvec" if len(slot["rotvec"]) == 3 and not slot["quat"] else None
        if len(slot["pos"]) != 3 or kind is None or len(slot["gripper"]) > 1:
            raise StateLayoutError(f"{arm or 'the'} arm's names give {len(slot['pos'])} position, {len(slot['quat'])} quaternion, "
                                   f"{len(slot['rotvec'])} axis-angle and {len(slot['gripper'])} gripper components; "
                                   f"need 3 + (4 or 3) + (1 or 0)")
        out[arm or single_arm] = {"pos": [slot["pos"][k] for k in range(3)], "kind": kind,
                                  "rot": [slot[kind][k] for k in range(len(slot[kind]))], "gripper": slot["gripper"].get(0)}
    return StateLayout("names", out)


def named_layout(name: str, single_arm: str) -> StateLayout:
    """One of :data:`STATE_LAYOUTS` by name."""
    if name not in STATE_LAYOUTS:
        raise StateLayoutError(f"unknown state layout {name!r} (known: {', '.join(STATE_LAYOUTS)})")
    width, arm_order, kind = STATE_LAYOUTS[name]
    per = width // len(arm_order)
    rot = 4 if kind == "quat" else 3
    arms = {}
    for k, arm in enumerate(arm_order):
        o = k * per
        arms[arm or single_arm] = {"pos": [o, o + 1, o + 2], "kind": kind, "rot": list(range(o + 3, o + 3 + rot)),
                                   "gripper": o + 3 + rot}
    return StateLayout(name, arms)


def resolve_layout(feature: dict[str, Any], opts: ReadOptions) -> StateLayout:
    """``--state-layout`` if given, else the feature names, else the width (:data:`STATE_LAYOUTS`)."""
    dim = int(feature["shape"][0])
    if opts.state_layout:
        lay = named_layout(opts.state_layout, opts.single_arm)
        if STATE_LAYOUTS[opts.state_layout][0] != dim:
            raise StateLayoutError(f"--state-layout {opts.state_layout} is {STATE_LAYOUTS[opts.state_layout][0]}-D, "
                                   f"'{STATE_KEY}' is {dim}-D")
        return lay
    names = _flat_names(feature.get("names"))
    if names is not None:
        if len(names) != dim:
            raise StateLayoutError(f"'{STATE_KEY}' is {dim}-D but names {len(names)} components")
        lay = layout_from_names(names, opts.single_arm)
        if lay is not None:
            return lay
    if dim not in _WIDTH_LAYOUT:
        raise StateLayoutError(f"'{STATE_KEY}' is {dim}-D; known layouts are {', '.join(f'{n} ({w}-D)' for n, (w, _, _) in STATE_LAYOUTS.items())} "
                               f"(pass --state-layout, or name the components in meta/info.json)")
    return named_layout(_WIDTH_LAYOUT[dim], opts.single_arm)


def _camera_key(feature_key: str, arms: list[str]) -> str:
    """Camera name for a feature: ``<arm>_wrist`` where the name says the arm (UMI's camera{j}_rgb is
    robot j's wrist, FastUMI's robot_0/robot_1 left/right), else the feature's own name."""
    name = feature_key[len(IMAGE_PREFIX):] if feature_key.startswith(IMAGE_PREFIX) else "wrist"
    arm = {"camera0_rgb": "right", "camera1_rgb": "left", "robot_0": "left", "robot_1": "right"}.get(name)
    if name == "wrist" and len(arms) == 1:
        arm = arms[0]
    return f"{arm}_wrist" if arm in arms else name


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
    with open(root / "meta" / "episodes.jsonl", encoding="utf-8-sig") as fh:
        return sorted((json.loads(line) for line in fh if line.strip()), key=lambda r: r["episode_index"])


class _Bad(Exception):
    def __init__(self, code: str, detail: str):
        super().__init__(detail)
        self.code = code


def _metadata(path: Path, opts: ReadOptions) -> tuple[dict[str, Any], str, float, dict[str, Any], bool, list, "StateLayout", int]:
    """(info, version, fps, features, is_v3, episodes, layout, state width); raises :class:`_Bad`."""
    try:
        info = json.loads((path / "meta" / "info.json").read_text(encoding="utf-8-sig"))
        version = str(info.get("codebase_version", ""))
        if "fps" not in info:
            raise ValueError("meta/info.json has no fps")
        fps = check_fps(info["fps"], "meta/info.json fps")
        features = info["features"]
        v3 = version.startswith("v3")
        episodes = _episodes_v3(path) if v3 else _episodes_v21(path)
    except Exception as exc:
        raise _Bad("unreadable_file", f"{path.name}: bad LeRobot metadata: {type(exc).__name__}: {exc}") from None
    if STATE_KEY not in features:
        raise _Bad("missing_stream", f"{path.name}: no '{STATE_KEY}' feature")
    try:
        dim = int(features[STATE_KEY]["shape"][0])
        layout = resolve_layout(features[STATE_KEY], opts)
    except (StateLayoutError, KeyError, TypeError, ValueError, IndexError) as exc:
        raise _Bad("unreadable_file", f"{path.name}: {exc}") from None
    return info, version, fps, features, v3, episodes, layout, dim


def list_ids(path: Path, episode_id: str, opts: ReadOptions) -> Iterator[str]:
    """Episode ids from the episode metadata alone (the container's id when it cannot be read)."""
    try:
        episodes = _metadata(path, opts)[5]
    except _Bad:
        return iter([episode_id])
    return iter([f"{episode_id}#{int(ep['episode_index']):06d}" for ep in episodes] or [episode_id])


def read(path: Path, episode_id: str, opts: ReadOptions) -> Iterator[LoadResult]:
    import pyarrow.parquet as pq

    try:
        info, version, fps, features, v3, episodes, layout, dim = _metadata(path, opts)
    except _Bad as bad:
        yield failure(episode_id, path, NAME, bad.code, str(bad))
        return
    arm_names = list(layout.arms)
    is_camera = lambda k: k.startswith(IMAGE_PREFIX) or k == "observation.image"  # noqa: E731 (v2.0: one image)
    video_keys = [k for k, f in features.items() if f.get("dtype") == "video" and is_camera(k)]
    image_keys = [k for k, f in features.items() if f.get("dtype") == "image" and is_camera(k)]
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
                if rows.size > opts.max_samples:
                    raise ValueError(f"{rows.size} rows, more than the {opts.max_samples} samples an episode may have")
                arms = layout.tracks(state_col[rows], t_ns)
                cameras: dict[str, CameraStream] = {}
                for key in video_keys:
                    cam = _camera_key(key, arm_names)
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
                    cameras[_camera_key(key, arm_names)] = CameraStream(
                        frames=ParquetImageFrames(data_file, key, lo, lo + int(rows.size)), t_ns=t_ns)
                tasks = ep.get("tasks") or tasks_by_index.get(idx, [])
                yield Episode(episode_id=eid, source=str(path), format=NAME, arms=arms, cameras=cameras,
                              task=str(tasks[0]) if tasks else "",
                              metadata={"codebase_version": version, "fps": fps, "episode_index": idx,
                                        "state_layout": layout.name})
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


#: writer conventions: "vista" = quat16/quat8 with l_/r_ names and <arm>_wrist cameras; "umi" = what
#: community converters of UMI zarr write (rotvec14/rotvec7, robot0 = right first, camera{j}_rgb)
CONVENTIONS = ("vista", "umi")
_UMI_ROBOT = {"right": 0, "left": 1}


def _arm_order(episode: Episode, convention: str) -> list[str]:
    names = episode.arm_names
    return sorted(names, key=lambda a: _UMI_ROBOT[a]) if convention == "umi" else names


def has_gripper(episode: Episode) -> bool:
    """Every arm has a gripper stream (False when none has: a pose-only episode, e.g. SLAM csv)."""
    grips = {a.gripper_width is not None for a in episode.arms.values()}
    if len(grips) > 1:
        raise NotRepresentable("one LeRobot state row holds a gripper for every arm or for none")
    return grips == {True}


def state_matrix(episode: Episode, convention: str = "vista") -> np.ndarray:
    """Episode -> state rows on the shared pose clock: ``(N, 16)`` / ``(N, 8)`` (vista) or
    ``(N, 14)`` / ``(N, 7)`` (umi: position, rotation vector, gripper per arm, robot0 first); without
    the gripper columns for a pose-only episode."""
    from vista_core.rotations import quat_to_rotvec

    order = _arm_order(episode, convention)
    grip = has_gripper(episode)
    ref = episode.arms[order[0]].t_ns
    blocks = []
    for name in order:
        arm = episode.arms[name]
        if not (np.array_equal(arm.t_ns, ref) and (not grip or arm.gripper_shares_pose_clock)):
            raise NotRepresentable("LeRobot rows need every stream on one clock")
        n = arm.n_samples
        if arm.position.shape[0] != n or arm.quat_xyzw.shape[0] != n or (grip and arm.gripper_width.shape[0] != n):
            raise NotRepresentable("LeRobot rows need equal-length streams")
        rot = quat_to_rotvec(arm.quat_xyzw) if convention == "umi" else arm.quat_xyzw
        blocks.append(np.concatenate([arm.position, rot] + ([arm.gripper_width[:, None]] if grip else []), axis=1))
    return np.concatenate(blocks, axis=1)


def _state_names(episode: Episode, convention: str) -> Any:
    order = _arm_order(episode, convention)
    grip = has_gripper(episode)
    if convention == "umi":
        comps = ["x", "y", "z", "rx", "ry", "rz"] + (["gripper"] if grip else [])
        if len(order) == 1:
            return [comps]  # umi2lerobot nests the list
        return [f"robot{_UMI_ROBOT[a]}_{c}" for a in order for c in comps]
    return [n for a in order for n in STATE_NAMES_16 if n.startswith(a[0] + "_") and (grip or not n.endswith("gripper"))]


def camera_feature(arm: str, convention: str) -> str:
    return f"{IMAGE_PREFIX}camera{_UMI_ROBOT[arm]}_rgb" if convention == "umi" else f"{IMAGE_PREFIX}{arm}_wrist"


def _features(episode: Episode, shape: tuple[int, int, int] | None, fps: int, codec: str,
              convention: str = "vista") -> dict[str, Any]:
    names = _state_names(episode, convention)
    dim = len(_flat_names(names) or [])
    feats: dict[str, Any] = {
        STATE_KEY: {"dtype": "float32", "shape": (dim,), "names": names},
        ACTION_KEY: {"dtype": "float32", "shape": (dim,), "names": names},
    }
    if shape is not None:
        for arm in _arm_order(episode, convention):
            feats[camera_feature(arm, convention)] = {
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


def write_v21(episodes: Sequence[Episode], root: Path, *, fps: int, convention: str = "vista") -> Path:
    """Write LeRobot codebase v2.1: per-episode parquet + per-episode mp4 per camera.

    ``convention="umi"`` writes what community converters of UMI data write (:data:`CONVENTIONS`).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    if not episodes:
        raise ValueError("no episodes to write")
    shape = _frame_shape(episodes[0])
    if convention not in CONVENTIONS:
        raise ValueError(f"unknown convention {convention!r}")
    feats = json.loads(json.dumps(_features(episodes[0], shape, fps, "h264", convention)))  # tuples -> JSON lists
    feats.update({k: {"dtype": d, "shape": [1], "names": None} for k, d in
                  (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"), ("index", "int64"), ("task_index", "int64"))})
    tasks: dict[str, int] = {}
    ep_lines, index, n_videos = [], 0, 0
    for e, ep in enumerate(episodes):
        state = state_matrix(ep, convention).astype(np.float32)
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
            key = camera_feature(arm, convention)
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


def write_v30(episodes: Iterable[Episode], root: Path, *, fps: int, repo_id: str = "vista/synthetic", vcodec: str = "h264",
              convention: str = "vista", on_skip: Callable[[Episode, Exception], None] | None = None) -> list[str]:
    """Write LeRobot codebase v3.0 through lerobot's ``LeRobotDataset.create`` / ``add_frame`` API;
    returns the ids of the episodes written, in order.

    Frame times are ``frame_index / fps`` (lerobot's own rule), so episodes must be sampled
    uniformly at ``fps``. Each episode is prepared whole (state rows, every frame decoded) before
    its first frame is added, so one that cannot be prepared leaves the dataset untouched: with
    ``on_skip`` it is reported there and the rest are written; without, the error is raised.
    """
    from datasets.utils.logging import disable_progress_bar
    from lerobot.configs import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    disable_progress_bar()

    root = Path(root)
    ds = None
    written: list[str] = []
    try:
        for ep in episodes:
            try:
                state, frames = _prepare_v30(ep, fps, convention)
                if ds is not None:
                    for key, imgs in frames.items():
                        want = tuple(ds.meta.features[key]["shape"]) if key in ds.meta.features else None
                        if want != tuple(imgs.shape[1:]):
                            raise NotRepresentable(f"{key} frames are {tuple(imgs.shape[1:])}, the dataset's {want}")
                    if set(frames) != {k for k in ds.meta.features if k.startswith(IMAGE_PREFIX)}:
                        raise NotRepresentable(f"cameras {sorted(frames)} differ from the dataset's")
                    if tuple(ds.meta.features[STATE_KEY]["shape"]) != (state.shape[1],):
                        raise NotRepresentable(f"a {state.shape[1]}-D state in a dataset of {ds.meta.features[STATE_KEY]['shape']}")
            except Exception as exc:
                if on_skip is None:
                    raise
                on_skip(ep, exc)
                continue
            if ds is None:
                shape = tuple(next(iter(frames.values())).shape[1:]) if frames else None
                ds = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=_features(ep, shape, fps, vcodec, convention),
                                           root=root, robot_type="umi", use_videos=True,
                                           rgb_encoder=RGBEncoderConfig(vcodec=vcodec))
            for i in range(state.shape[0]):
                frame = {STATE_KEY: state[i], ACTION_KEY: state[i], "task": ep.task}
                for key, imgs in frames.items():
                    frame[key] = imgs[i]
                ds.add_frame(frame)
            with _native_stderr_silenced():  # the encoder prints its statistics through FFmpeg's own log
                ds.save_episode()
            written.append(ep.episode_id)
    finally:
        if ds is not None:
            ds.finalize()
    if ds is None:
        raise NotRepresentable("no episode could be written")
    return written


def _prepare_v30(ep: Episode, fps: int, convention: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """State rows and every camera's frames of one episode, checked for lerobot v3."""
    from vista_core.episode import uniform_timestamps_ns

    state = state_matrix(ep, convention).astype(np.float32)
    t = ep.arms[ep.arm_names[0]].t_ns
    if not np.array_equal(t, uniform_timestamps_ns(len(t), fps, int(t[0]) if len(t) else 0)):
        raise NotRepresentable("lerobot v3 writes frame_index / fps as the time: samples must be uniform")
    frames = {}
    for arm in _arm_order(ep, convention):
        cam = ep.cameras.get(f"{arm}_wrist")
        if cam is None or cam.frames.count() != state.shape[0]:
            raise NotRepresentable("lerobot v3 frames need one image per camera per row")
        imgs = cam.frames.read(range(state.shape[0]))
        if imgs.shape[0] != state.shape[0]:
            raise NotRepresentable(f"{arm} camera decoded {imgs.shape[0]} frames for {state.shape[0]} rows")
        frames[camera_feature(arm, convention)] = imgs
    return state, frames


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


FORMAT = FormatSpec(name=NAME, is_dir_format=True, detect=detect, read=read, list_ids=list_ids)
