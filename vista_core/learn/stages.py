"""What each training stage optimizes and which parameters it may change.

* ``stage1``: token loss over the VQA + FAST mixture; the backbone trains, the expert is frozen
  (it receives no gradient in this stage anyway).
* ``stage2``: flow-matching loss; the backbone is frozen (``requires_grad`` off, its prefix
  computed outside the autograd graph) so its tensors stay bit-identical; the expert trains.
* ``finetune``: flow loss through the backbone + ``finetune_token_weight`` x token loss on a
  strictly validated export; every parameter trains.

Flow time: ``τ = 1 − (0.001 + 0.999 u)``, ``u ~ Beta(1.5, 1)``, which (τ = 0 being noise) puts more
weight on noisy times, as π0 does. Noise and τ of step ``k`` come from a generator seeded by
(seed, k, rank), so a resumed run draws what the uninterrupted one would have.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch

from vista_core.learn.model import VistaModel

OBJECTIVE = {"stage1": "token", "stage2": "flow", "finetune": "finetune"}


def set_trainable(model: VistaModel, stage: str) -> list[torch.nn.Parameter]:
    """Switch ``requires_grad`` for ``stage``; returns the trainable parameters."""
    train_backbone = stage in ("stage1", "finetune")
    train_expert = stage in ("stage2", "finetune")
    for p in model.backbone.parameters():
        p.requires_grad_(train_backbone)
    for p in model.expert.parameters():
        p.requires_grad_(train_expert)
    return [p for p in model.parameters() if p.requires_grad]


def flow_draws(seed: int, step: int, rank: int, batch: int, horizon: int, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(noise (B, H, A), τ (B,)) for one step."""
    rng = np.random.default_rng([seed, step, rank, 0xF10])
    noise = torch.from_numpy(rng.standard_normal((batch, horizon, dim)).astype(np.float32))
    tau = 1.0 - (0.001 + 0.999 * rng.beta(1.5, 1.0, size=batch))
    return noise, torch.from_numpy(tau.astype(np.float32))


def fingerprint(module: torch.nn.Module) -> str:
    """sha256 over every tensor's bytes in state-dict order (bit-identity check)."""
    h = hashlib.sha256()
    for name, t in module.state_dict().items():
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()
