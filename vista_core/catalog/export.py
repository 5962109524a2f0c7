"""Export selected episodes as a LeRobot v3.0 dataset (through lerobot's own API).

Each episode is first put on one uniform clock at ``fps`` over the span all its arms and cameras
share: positions and gripper widths linearly interpolated, orientations by SLERP (from usable
samples only; a tracker-lost sample is bridged), each camera's frame the one nearest in time.
Quaternions are written sign-continuous (each in the hemisphere of the one before), so q and -q
flips in the source never become jumps in the training targets. The UMI state/action convention is kept (16-D dual arm / 8-D one
arm), both wrist videos and the task text. The selection (policy, threshold, score version,
per-episode scores) is written to ``meta/vista_selection.json`` beside lerobot's metadata.
"""

from __future__ import annotations

import json
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from vista_core.episode import NS_PER_S, ArmTrack, CameraStream, Episode, IndexedFrames, LoadFailure
from vista_core.formats.base import NotRepresentable
from vista_core.replay.alignment import resample, resample_quat, usable_gripper, usable_track
from vista_core.rotations import continuous_hemisphere


def slowed(ep: Episode, k: float) -> Episode:
    """``ep`` played ``k`` times slower: every time stamp (pose, gripper, frames) times ``k``, the
    same samples and frames -- a retimed demonstration."""
    if k == 1.0:
        return ep
    arms = {name: ArmTrack(t_ns=np.round(a.t_ns * k).astype(np.int64), position=a.position, quat_xyzw=a.quat_xyzw,
                           gripper_width=a.gripper_width,
                           gripper_t_ns=None if a.gripper_t_ns is None else np.round(a.gripper_t_ns * k).astype(np.int64),
                           gripper_normalized=a.gripper_normalized, tracking_ok=a.tracking_ok)
            for name, a in ep.arms.items()}
    cams = {key: CameraStream(frames=c.frames, t_ns=np.round(c.t_ns * k).astype(np.int64), intrinsics=c.intrinsics)
            for key, c in ep.cameras.items()}
    return Episode(ep.episode_id, ep.source, ep.format, arms, cams, ep.task, {**ep.metadata, "retime_factor": k}, ep.expects)


def uniform_episode(ep: Episode, fps: float) -> Episode:
    """``ep`` on a uniform clock at ``fps`` (see module doc); raises ValueError when it cannot be."""
    tracks = {name: usable_track(a) for name, a in ep.arms.items()}
    for name, (t, _, _) in tracks.items():
        if t.size < 2:
            raise ValueError(f"{name} arm has fewer than two usable pose samples")
    for key, c in ep.cameras.items():
        if c.t_ns.size < 1:
            raise ValueError(f"camera {key} has no frame times")
    starts = [int(t[0]) for t, _, _ in tracks.values()] + [int(c.t_ns[0]) for c in ep.cameras.values()]
    ends = [int(t[-1]) for t, _, _ in tracks.values()] + [int(c.t_ns[-1]) for c in ep.cameras.values()]
    start, end = max(starts), min(ends)
    if end <= start:
        raise ValueError(f"{ep.episode_id}: streams share no time span")
    # a span of k periods comes back short when its times were stored as float32 seconds
    # (LeRobot's ``timestamp``: 95 ns at 2.6 s, 61 us at 1000 s): within 1 % of a period it counts
    # as k periods; the clock stays uniform, and the streams are read at times held inside the span
    n = int(np.floor((end - start) * fps / NS_PER_S + 0.01)) + 1
    uniform = start + np.round(np.arange(n) * NS_PER_S / fps).astype(np.int64)
    t_new = uniform - uniform[0]
    grid = np.minimum(uniform, end)
    arms = {}
    for name, a in ep.arms.items():
        t, pos, q = tracks[name]
        grip = usable_gripper(a, grid)
        if a.gripper_width is not None and grip is None:
            raise ValueError(f"{name} gripper has fewer than two finite samples")
        arms[name] = ArmTrack(t_ns=t_new, position=resample(t, pos, grid),
                              quat_xyzw=continuous_hemisphere(resample_quat(t, q, grid)),
                              gripper_width=grip, gripper_t_ns=t_new if grip is not None else None,
                              gripper_normalized=a.gripper_normalized)
    cams = {}
    for key, c in ep.cameras.items():
        if c.t_ns.size == 1:
            nearest = np.zeros(n, dtype=np.int64)
        else:
            idx = np.clip(np.searchsorted(c.t_ns, grid), 1, len(c.t_ns) - 1)
            nearest = np.where(np.abs(c.t_ns[idx - 1] - grid) <= np.abs(c.t_ns[idx] - grid), idx - 1, idx)
        cams[key] = CameraStream(frames=IndexedFrames(c.frames, nearest), t_ns=t_new, intrinsics=c.intrinsics)
    return Episode(ep.episode_id, ep.source, ep.format, arms, cams, ep.task, dict(ep.metadata), ep.expects)


@dataclass
class ExportResult:
    """What an export wrote: the main dataset folder (None when nothing could be written), every
    dataset by arm layout, ``{episode_id: dataset}`` for each episode written (in order), and
    ``{episode_id: reason}`` for each selected episode it had to skip."""

    dataset: Path | None
    datasets: dict[str, Path]
    written: dict[str, Path]
    skipped: dict[str, str]


def export_lerobot(items: Iterable[Episode | LoadFailure], root: Path, *, fps: int, selection: dict[str, Any],
                   repo_id: str = "vista/export") -> ExportResult:
    """Write ``items`` (uniformised) as LeRobot v3.0 at ``root``.

    A LeRobot dataset has one state layout, so episodes are grouped by their arms (and whether they
    carry a gripper): the largest group (dual-arm data, usually) is written at ``root``, any other
    beside it as ``<root>-<layout>`` (for example pose-only single-arm UMI SLAM episodes in
    ``export-right-pose-only``). An item that can no longer be read (a
    :class:`LoadFailure`), put on the uniform clock or written is skipped and its reason recorded --
    in the result and in each dataset's ``meta/vista_selection.json`` -- and every other episode is
    exported.
    """
    from vista_core.formats.lerobot import write_v30

    root = Path(root)
    if root.exists():
        raise FileExistsError(f"{root} exists; export into a new folder")
    skipped: dict[str, str] = {}
    groups: dict[str, list[Episode]] = {}
    for item in items:
        if isinstance(item, LoadFailure):
            skipped[item.episode_id] = f"{item.code}: {item.detail}"
            continue
        try:
            ep = uniform_episode(item, fps)
        except Exception as exc:  # noqa: BLE001 - one episode never costs the others
            skipped[item.episode_id] = f"cannot resample: {exc}"
            continue
        pose_only = all(a.gripper_width is None for a in ep.arms.values())
        groups.setdefault("+".join(ep.arm_names) + ("+pose-only" if pose_only else ""), []).append(ep)

    def skip(ep: Episode, exc: Exception) -> None:
        skipped[ep.episode_id] = f"cannot write: {type(exc).__name__}: {exc}"

    datasets: dict[str, Path] = {}
    written: dict[str, list[str]] = {}
    order = sorted(groups, key=lambda k: (-len(groups[k]), k))
    for k, arms in enumerate(order):
        where = root if k == 0 else root.with_name(f"{root.name}-{arms.replace('+', '-')}")
        if where.exists():
            for ep in groups[arms]:
                skipped[ep.episode_id] = f"cannot write: {where} exists"
            continue
        try:
            written[arms] = write_v30(groups[arms], where, fps=fps, repo_id=repo_id, on_skip=skip)
        except NotRepresentable:  # not one episode of the group could be written
            continue
        datasets[arms] = where
    for arms, where in datasets.items():
        record = {**selection, "layout": arms, "exported": written[arms],
                  "skipped": [{"episode_id": e, "reason": r} for e, r in sorted(skipped.items())],
                  "datasets": {a: str(p) for a, p in datasets.items()}}
        (where / "meta" / "vista_selection.json").write_text(json.dumps(record, indent=1, default=str))
    main = datasets.get(order[0]) if order else None
    return ExportResult(main, datasets, {e: datasets[a] for a in order if a in datasets for e in written[a]}, skipped)
