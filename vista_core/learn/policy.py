"""Inference: a trained checkpoint behind the policy interface the deployment service uses.

``ChunkPolicy.infer(observations)`` takes, per robot, ``{"images": [HxWx3 uint8 RGB per camera],
"state": (D,) UMI state (xyz m, quaternion xyzw, gripper m per arm), "task": str}`` and returns
one action chunk per robot, ``(H, D)`` in the same absolute units as the state.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, Sequence

import numpy as np
import torch

from vista_core.learn.normalize import to_absolute


class ChunkPolicy(Protocol):
    horizon: int
    version: str

    def infer(self, observations: Sequence[dict[str, Any]]) -> list[np.ndarray]: ...


class VistaPolicy:
    """A VISTA checkpoint: preprocessing, 10-step Euler flow sampling, delta -> absolute."""

    def __init__(self, folder: str | Path, device: str = "cpu", num_steps: int | None = None, seed: int = 0):
        from vista_core.learn.checkpoint import load_checkpoint

        self.model, self.pre, self.meta = load_checkpoint(folder, device)
        self.model.eval()
        self.device = torch.device(device)
        self.num_steps = num_steps
        self.horizon = self.model.cfg.horizon
        self.version = f"{self.meta.get('name', 'vista')}@{self.meta.get('stage')}-{self.meta.get('step')}-{self.meta['weights_sha256'][:8]}"
        self._gen = torch.Generator(device="cpu").manual_seed(seed)

    def infer(self, observations: Sequence[dict[str, Any]], noise: torch.Tensor | None = None) -> list[np.ndarray]:
        """One absolute chunk (H, D) per observation; ``noise`` (B, H, A) fixes the flow's start."""
        dim = self.pre.fast.action_dim
        h = self.horizon
        items = [{"images": list(o["images"]), "state": np.asarray(o["state"], dtype=np.float64),
                  "actions": np.repeat(np.asarray(o["state"], dtype=np.float64)[None, :dim], h, 0),
                  "is_pad": np.zeros(h, dtype=bool), "task": o.get("task", "")} for o in observations]
        batch = self.pre.collate([self.pre.action_sample(it, with_target=False) for it in items]).to(self.device)
        if noise is None:
            noise = torch.randn(len(items), h, self.model.cfg.action_dim, generator=self._gen)
        noise = noise.to(self.device)
        z = self.model.sample_actions(batch, noise=noise, num_steps=self.num_steps).float().cpu().numpy()[:, :, :dim]
        out = []
        for zi, it in zip(z, items):
            delta = self.pre.action_stats.denormalize(zi)
            out.append(to_absolute(delta, it["state"][:dim], self.pre.delta_mask))
        return out
