"""Ground truth of synthetic episodes, kept next to the files they were written to.

A writer of synthetic episodes stores ``<container>.vista-scene.json`` beside the container (a
sibling, so no reader ever sees it): for each episode, in container order, the scene objects, the
fisheye camera model and, per camera, the timestamps (ns) and world poses the frames were rendered
from (position m, quaternion xyzw); a strained demonstration (:mod:`vista_core.synth.strained`)
also carries what was done to it (``strain``). Faults injected after rendering do not change these poses, so
the truth stays exact for the pixels. :func:`truth_for_frame` finds the pose of a decoded frame by
its timestamp.
"""

from __future__ import annotations

import copy
import functools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from vista_core import atomic
from vista_core.episode import Episode, IndexedFrames
from vista_core.synth.scene import FisheyeCamera, RenderedFrames, Scene, SceneObject

SIDECAR_SUFFIX = ".vista-scene.json"
SIDECAR_VERSION = 1


@dataclass(frozen=True)
class FrameTruth:
    """What the generator knows about one frame: the scene, the camera and its world pose."""

    scene: Scene
    camera: FisheyeCamera
    position: NDArray[np.float64]  # (3,) m, world
    quat_xyzw: NDArray[np.float64]  # (4,)


def sidecar_path(container: str | Path) -> Path:
    p = Path(container)
    return p.with_name(p.name + SIDECAR_SUFFIX)


def _rendered(frames: Any) -> tuple[RenderedFrames, list[int]] | None:
    keep: list[int] | None = None
    while isinstance(frames, IndexedFrames):
        keep = frames.keep if keep is None else [frames.keep[i] for i in keep]
        frames = frames.base
    if not isinstance(frames, RenderedFrames):
        return None
    return frames, (keep if keep is not None else list(range(frames.count())))


def episode_truth(ep: Episode) -> dict[str, Any] | None:
    """The JSON-able truth of a synthetic episode (None when its frames are not rendered)."""
    cams: dict[str, Any] = {}
    scene: Scene | None = None
    camera: FisheyeCamera | None = None
    for key, stream in ep.cameras.items():
        found = _rendered(stream.frames)
        if found is None:
            continue
        rf, keep = found
        scene, camera = rf.scene, rf.camera
        n = min(len(keep), int(stream.t_ns.shape[0]))
        cams[key] = {"t_ns": [int(t) for t in stream.t_ns[:n]],
                     "position": rf.positions[keep[:n]].round(9).tolist(),
                     "quat_xyzw": rf.quats[keep[:n]].round(12).tolist()}
    if scene is None or camera is None:
        return None
    return {"objects": [{"label": o.label, "center_xy": list(o.center_xy), "half_xy": list(o.half_xy), "yaw": o.yaw,
                         "color": list(o.color)} for o in scene.objects],
            "camera": {"model": "equidistant", "width": camera.width, "height": camera.height, "fov_deg": camera.fov_deg},
            "cameras": cams, **({"strain": ep.metadata["strain"]} if "strain" in ep.metadata else {})}


def write_sidecar(container: str | Path, episodes: Sequence[Episode]) -> Path | None:
    """Store the truth of ``episodes`` next to ``container`` (nothing when none is synthetic)."""
    truths = [episode_truth(ep) for ep in episodes]
    if all(t is None for t in truths):
        return None
    path = sidecar_path(container)
    atomic.write_text(path, json.dumps({"version": SIDECAR_VERSION, "episodes": truths}))
    return path


_INDEX = re.compile(r"#(\d+)$")


@functools.lru_cache(maxsize=2)
def _sidecar_episodes(path: str, inode: int, mtime_ns: int, size: int) -> list[dict[str, Any]]:
    """The episodes of the sidecar at ``path``, parsed once per version of the file (a sidecar holds
    every frame's pose: 3.4 MB for 200 episodes, ~50 ms to parse; readers ask per episode)."""
    data = json.loads(Path(path).read_text())
    if data.get("version") != SIDECAR_VERSION:
        raise ValueError(f"{path}: unsupported scene sidecar version {data.get('version')!r}")
    return data.get("episodes", [])


def load_truth(source: str | Path, episode_id: str) -> dict[str, Any] | None:
    """The stored truth of the episode ``episode_id`` read from container ``source``, or None (a copy:
    the parsed sidecar is kept while the file is unchanged)."""
    path = sidecar_path(source)
    if not path.is_file():
        return None
    st = path.stat()
    eps = _sidecar_episodes(str(path), st.st_ino, st.st_mtime_ns, st.st_size)
    m = _INDEX.search(episode_id)
    k = int(m.group(1)) if m else 0
    return copy.deepcopy(eps[k]) if k < len(eps) else None


def truth_for_frame(truth: dict[str, Any], view: str, t_ns: int, tolerance_ns: int = 5_000_000) -> FrameTruth | None:
    """The truth for the frame of camera ``view`` at ``t_ns`` (nearest stored time within tolerance)."""
    cam = truth.get("cameras", {}).get(view)
    if not cam or not cam["t_ns"]:
        return None
    ts = np.asarray(cam["t_ns"], dtype=np.int64)
    i = int(np.argmin(np.abs(ts - int(t_ns))))
    if abs(int(ts[i]) - int(t_ns)) > tolerance_ns:
        return None
    return frame_truth_from_json({"objects": truth["objects"], "camera": truth["camera"],
                                  "position": cam["position"][i], "quat_xyzw": cam["quat_xyzw"][i]})


def frame_truth_from_json(d: dict[str, Any]) -> FrameTruth:
    """A :class:`FrameTruth` from ``{"objects", "camera", "position", "quat_xyzw"}`` (as stored per frame)."""
    objs = tuple(SceneObject(o["label"], tuple(o["center_xy"]), tuple(o["half_xy"]), float(o["yaw"]), tuple(o["color"]))  # type: ignore[arg-type]
                 for o in d["objects"])
    c = d["camera"]
    return FrameTruth(Scene(objects=objs), FisheyeCamera(width=int(c["width"]), height=int(c["height"]), fov_deg=float(c["fov_deg"])),
                      np.asarray(d["position"], dtype=np.float64), np.asarray(d["quat_xyzw"], dtype=np.float64))
