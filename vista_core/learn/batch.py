"""The model's input batch (tensors; built by :mod:`vista_core.learn.data`)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch


@dataclass
class Batch:
    """B samples. Images in [-1, 1]; actions and state in normalized model units, zero-padded.

    ``prompt[i]`` / ``target[i]``: 1-D token ids (the target is what the token loss predicts:
    FAST ids mapped into the vocabulary tail, or VQA answer tokens, then EOS; empty when none).
    ``action_mask`` marks real steps x real dims; ``has_actions`` marks action samples.
    """

    images: torch.Tensor          # (B, C, 3, S, S)
    image_mask: torch.Tensor      # (B, C) bool
    prompt: list[torch.Tensor]
    target: list[torch.Tensor]
    actions: torch.Tensor         # (B, H, A)
    action_mask: torch.Tensor     # (B, H, A) bool
    has_actions: torch.Tensor     # (B,) bool
    state: torch.Tensor           # (B, Ds)

    def __len__(self) -> int:
        return int(self.image_mask.shape[0])

    def to(self, device: torch.device | str) -> "Batch":
        moved = {}
        for f in fields(self):
            v = getattr(self, f.name)
            moved[f.name] = [t.to(device) for t in v] if isinstance(v, list) else v.to(device)
        return Batch(**moved)

    def select(self, idx: list[int]) -> "Batch":
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = [v[i] for i in idx] if isinstance(v, list) else v[idx]
        return Batch(**out)
