"""Export selected episodes as a LeRobot v3.0 dataset (through lerobot's own API).

Each episode is first put on one uniform clock at ``fps`` over the span all its arms and cameras
share: positions and gripper widths linearly interpolated, orientations by SLERP, each camera's
frame the one nearest in time. The UMI state/action convention is kept (16-D dual arm / 8-D one
arm), both wrist videos and the task text. The selection (policy, threshold, score version,
per-episode scores) is written to ``meta/vista_selection.json`` beside lerobot's metadata.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from vista_core.episode import ArmTrack, CameraStream, Episode, IndexedFrames, NS_PER_S
from vista_core.replay.alignment import resample, resample_quat


def uniform_episode(ep: Episode, fps: float) -> Episode:
    """``ep`` on a uniform clock at ``fps`` (see module doc)."""
    starts = [int(a.t_ns[0]) for a in ep.arms.values()] + [int(c.t_ns[0]) for c in ep.cameras.values()]
    ends = [int(a.t_ns[-1]) for a in ep.arms.values()] + [int(c.t_ns[-1]) for c in ep.cameras.values()]
    start, end = max(starts), min(ends)
    if end <= start:
        raise ValueError(f"{ep.episode_id}: streams share no time span")
    n = int(np.floor((end - start) * fps / NS_PER_S)) + 1
    grid = start + np.round(np.arange(n) * NS_PER_S / fps).astype(np.int64)
    t_new = grid - grid[0]
    arms = {}
    for name, a in ep.arms.items():
        q = a.quat_xyzw / np.linalg.norm(a.quat_xyzw, axis=1, keepdims=True)
        grip = resample(a.gripper_t_ns, a.gripper_width[:, None], grid)[:, 0] if a.gripper_width is not None else None
        arms[name] = ArmTrack(t_ns=t_new, position=resample(a.t_ns, a.position, grid), quat_xyzw=resample_quat(a.t_ns, q, grid),
                              gripper_width=grip, gripper_t_ns=t_new if grip is not None else None,
                              gripper_normalized=a.gripper_normalized)
    cams = {}
    for key, c in ep.cameras.items():
        idx = np.clip(np.searchsorted(c.t_ns, grid), 1, len(c.t_ns) - 1)
        nearest = np.where(np.abs(c.t_ns[idx - 1] - grid) <= np.abs(c.t_ns[idx] - grid), idx - 1, idx)
        cams[key] = CameraStream(frames=IndexedFrames(c.frames, nearest), t_ns=t_new, intrinsics=c.intrinsics)
    return Episode(ep.episode_id, ep.source, ep.format, arms, cams, ep.task, dict(ep.metadata))


def export_lerobot(episodes: Sequence[Episode], root: Path, *, fps: int, selection: dict[str, Any],
                   repo_id: str = "vista/export") -> Path:
    """Write ``episodes`` (uniformised) as LeRobot v3.0 at ``root``; returns ``root``."""
    from vista_core.formats.lerobot import write_v30

    root = Path(root)
    if root.exists():
        raise FileExistsError(f"{root} exists; export into a new folder")
    uniform = [uniform_episode(ep, fps) for ep in episodes]
    write_v30(uniform, root, fps=fps, repo_id=repo_id)
    (root / "meta" / "vista_selection.json").write_text(json.dumps(selection, indent=1, default=str))
    return root
