"""Temporal ensembling of overlapping action chunks (ACT), or the latest chunk only.

A chunk predicts targets at times ``t_start + k dt`` (k = 0..H-1). For a control time ``t``, each
stored chunk that covers ``t`` contributes its step ``k = round((t - t_start) / dt)``. With the
contributing chunks ordered oldest first (i = 0 the oldest), ACT weights them
``w_i = exp(-m i) / Σ_j exp(-m j)`` (m = 0.01 by default) and averages:

* positions and gripper widths: ``Σ w_i x_i``;
* orientations: the weighted sum of the quaternions after flipping each onto the oldest one's
  hemisphere, normalized (exact when they agree; the usual small-angle mean otherwise).

``latest`` mode uses only the newest covering chunk. Chunks whose last step is before ``t`` are
dropped; chunks older than ``max_age_s`` never contribute.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Chunk:
    t_start_ns: int
    dt_s: float
    poses: np.ndarray     # (H, A, 7)
    gripper: np.ndarray   # (H, A)
    model_version: str = ""

    def step_at(self, t_ns: int) -> int | None:
        k = int(round((t_ns - self.t_start_ns) / (self.dt_s * 1e9)))
        return k if 0 <= k < self.poses.shape[0] else None

    @property
    def end_ns(self) -> int:
        return self.t_start_ns + int(round((self.poses.shape[0] - 1) * self.dt_s * 1e9))


@dataclass(frozen=True)
class Target:
    poses: np.ndarray     # (A, 7)
    gripper: np.ndarray   # (A,)
    model_version: str
    source_t_ns: int      # t_start of the newest contributing chunk (its observation's time)
    n_chunks: int


class TemporalEnsembler:
    def __init__(self, mode: str = "act", m: float = 0.01, max_age_s: float = 1.0, max_chunks: int = 64):
        if mode not in ("act", "latest"):
            raise ValueError(f"ensemble mode {mode!r} (act or latest)")
        self.mode, self.m, self.max_age_ns, self.max_chunks = mode, m, int(max_age_s * 1e9), max_chunks
        self.chunks: list[Chunk] = []

    def add(self, chunk: Chunk) -> None:
        self.chunks.append(chunk)
        self.chunks.sort(key=lambda c: c.t_start_ns)
        del self.chunks[: max(0, len(self.chunks) - self.max_chunks)]

    def clear(self) -> None:
        self.chunks.clear()

    def target_at(self, t_ns: int) -> Target | None:
        """The fused target for time ``t_ns``, or None when no fresh chunk covers it."""
        self.chunks = [c for c in self.chunks if c.end_ns >= t_ns - 1]
        live = [(c, k) for c in self.chunks if t_ns - c.t_start_ns <= self.max_age_ns and (k := c.step_at(t_ns)) is not None]
        if not live:
            return None
        if self.mode == "latest":
            live = live[-1:]
        w = np.exp(-self.m * np.arange(len(live)))
        w = w / w.sum()
        pos = sum(wi * c.poses[k, :, :3] for wi, (c, k) in zip(w, live))
        grip = sum(wi * c.gripper[k] for wi, (c, k) in zip(w, live))
        ref = live[0][0].poses[live[0][1], :, 3:]
        quat = np.zeros_like(ref)
        for wi, (c, k) in zip(w, live):
            q = c.poses[k, :, 3:]
            sign = np.where(np.sum(q * ref, axis=1, keepdims=True) < 0, -1.0, 1.0)
            quat += wi * sign * q
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        newest = live[-1][0]
        return Target(np.concatenate([pos, quat], axis=1), np.asarray(grip, dtype=np.float64), newest.model_version,
                      newest.t_start_ns, len(live))
