"""Frame sampling from episodes: both wrist views, ``n`` frames per view, seeded.

Which frames are taken depends only on ``(seed, episode content hash, view)``, so a re-run picks
the same frames and a changed episode gets a fresh draw. Frames are decoded only here, one read
call per view (a video is opened once).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vista_core.episode import Episode


@dataclass
class SampledFrame:
    """One decoded wrist frame. ``t_ns``: the camera clock (ns); ``image``: uint8 RGB (H, W, 3)."""

    episode_id: str
    view: str
    frame_index: int
    t_ns: int
    image: NDArray[np.uint8]
    task: str = ""
    source: str = ""
    format: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def wrist_views(ep: Episode) -> list[str]:
    """Camera keys that are wrist views (``*wrist*``), else every camera, sorted."""
    keys = sorted(ep.cameras)
    wrist = [k for k in keys if "wrist" in k.lower()]
    return wrist or keys


def choose_indices(n_available: int, n: int, seed: int, key: str) -> list[int]:
    """``min(n, n_available)`` distinct frame indices, sorted, drawn uniformly with a seed per ``key``."""
    if n_available <= 0 or n <= 0:
        return []
    digest = hashlib.sha256(f"{seed}\0{key}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
    k = min(n, n_available)
    return sorted(int(i) for i in rng.choice(n_available, size=k, replace=False))


def sample_frames(ep: Episode, n_per_view: int, seed: int = 0, views: list[str] | None = None) -> list[SampledFrame]:
    """Decode ``n_per_view`` random frames from each wrist view of ``ep`` (in time order)."""
    out: list[SampledFrame] = []
    content = ep.content_hash()
    for view in views or wrist_views(ep):
        cam = ep.cameras.get(view)
        if cam is None:
            continue
        n_avail = min(cam.frames.count(), int(cam.t_ns.shape[0]))
        idx = choose_indices(n_avail, n_per_view, seed, f"{content}/{view}")
        if not idx:
            continue
        images = cam.frames.read(idx)
        for i, img in zip(idx, images):
            out.append(SampledFrame(ep.episode_id, view, i, int(cam.t_ns[i]), np.ascontiguousarray(img),
                                    task=ep.task, source=ep.source, format=ep.format))
    return out
