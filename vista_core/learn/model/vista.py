"""The VISTA model: backbone (next-token head) + flow-matching action expert.

Objectives (paper §3.4, SPEC §8):

* token loss (Stage 1): ``L = mean_i [ (1/|y_i|) sum_k -log p(y_ik | x_i, y_i<k) ]`` over the
  samples ``i`` of the batch, ``y`` the target tokens (FAST action ids or VQA answer tokens + EOS);
* flow loss (Stage 2 / fine-tune): with ``ε ~ N(0, I)`` and ``τ ∈ [0, 1]``,
  ``a_τ = (1 − τ) ε + τ a`` and ``L = mean_i ‖(v(a_τ, τ | prefix) − (a − ε)) ⊙ m_i‖² / |m_i|``,
  ``m`` the mask of real steps and dims;
* inference: ``x ← ε``, then ``num_steps`` Euler steps ``x ← x + v(x, τ) / num_steps`` for
  ``τ = 0, 1/n, …``: the normalized action chunk at ``τ = 1``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from vista_core.learn.batch import Batch
from vista_core.learn.model.backbone import Backbone
from vista_core.learn.model.config import ModelConfig
from vista_core.learn.model.expert import ActionExpert


class VistaModel(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg.check()
        self.backbone = Backbone(cfg)
        self.expert = ActionExpert(cfg)
        self._checkpointed_decoder: list[nn.Module] = []  # decoder modules with checkpointing on

    def gradient_checkpointing_enable(self) -> None:
        """Recompute layer activations in the backward pass (vision tower, decoder, expert): peak
        activation memory ~ one layer's instead of all layers', for ~30 % more compute."""
        self.backbone.vision_tower.gradient_checkpointing_enable({"use_reentrant": False})
        self.backbone.language_model.gradient_checkpointing_enable({"use_reentrant": False})
        self.expert.gradient_checkpointing = True
        self._checkpointed_decoder = [m for m in self.backbone.text_model.modules() if getattr(m, "gradient_checkpointing", False)]

    def forward(self, batch: Batch, objective: str, noise: torch.Tensor | None = None, tau: torch.Tensor | None = None,
                token_weight: float = 1.0) -> torch.Tensor:
        """One training objective (a single ``forward`` per step, as DDP wants):
        ``token`` (Stage 1), ``flow`` (Stage 2, backbone outside the graph) or ``finetune``
        (flow loss through the backbone + ``token_weight`` x token loss)."""
        if objective == "token":
            return self.token_loss(batch)
        if objective == "flow":
            return self.flow_loss(batch, noise, tau, backbone_grad=False)
        if objective == "finetune":
            loss = self.flow_loss(batch, noise, tau, backbone_grad=True)
            return loss + token_weight * self.token_loss(batch) if token_weight > 0 else loss
        raise ValueError(f"unknown objective {objective!r}")

    # --- token objective ---------------------------------------------------------------------
    def token_loss(self, batch: Batch) -> torch.Tensor:
        """Per-sample mean next-token cross-entropy over target tokens, averaged over samples with targets."""
        seqs = [torch.cat([p, t]) for p, t in zip(batch.prompt, batch.target)]
        emb, mask, starts = self.backbone.embed_sequence(batch.images, batch.image_mask, seqs)
        prefix = starts + torch.tensor([p.numel() for p in batch.prompt], device=starts.device)  # images + prompt
        h = self.backbone.hidden(emb, mask, prefix).last_hidden_state
        rows, cols, labels, owner = [], [], [], []
        for i, (p, t) in enumerate(zip(batch.prompt, batch.target)):
            if t.numel() == 0:
                continue
            first = int(starts[i]) + p.numel() - 1  # hidden state that predicts target[0]
            rows.append(torch.full((t.numel(),), i, device=h.device))
            cols.append(torch.arange(first, first + t.numel(), device=h.device))
            labels.append(t)
            owner.append(torch.full((t.numel(),), len(owner), device=h.device))
        if not rows:
            return h.sum() * 0.0
        r, c, y, o = (torch.cat(x) for x in (rows, cols, labels, owner))
        logits = self.backbone.language_model.lm_head(h[r, c]).float()
        nll = F.cross_entropy(logits, y, reduction="none")
        n = len(labels)
        per_sample = torch.zeros(n, device=h.device).scatter_add(0, o, nll) / torch.bincount(o, minlength=n).float()
        return per_sample.mean()

    # --- flow objective ----------------------------------------------------------------------
    def prefix_kv(self, batch: Batch) -> tuple[list[tuple[torch.Tensor, torch.Tensor]], torch.Tensor]:
        """Per-layer (keys, values) of the prefix (images + prompt) and its mask (B, L)."""
        emb, mask, _ = self.backbone.embed_sequence(batch.images, batch.image_mask, batch.prompt)
        # the expert needs the decoder's cache, which gradient checkpointing would drop: off for this call
        flagged = self._checkpointed_decoder
        before = [m.gradient_checkpointing for m in flagged]
        for m in flagged:
            m.gradient_checkpointing = False
        try:
            cache = self.backbone.hidden(emb, mask, use_cache=True).past_key_values
        finally:
            for m, on in zip(flagged, before):
                m.gradient_checkpointing = on
        return [(layer.keys, layer.values) for layer in cache.layers], mask

    def velocity(self, x_tau, tau, kv, mask) -> torch.Tensor:
        return self.expert(x_tau, tau, kv, mask)

    def flow_loss(self, batch: Batch, noise: torch.Tensor, tau: torch.Tensor, backbone_grad: bool = False) -> torch.Tensor:
        """Flow-matching loss on the action samples; ``noise`` (B, H, A), ``tau`` (B,)."""
        sel = batch.has_actions
        if not bool(sel.any()):
            raise ValueError("a flow-matching step needs at least one action sample in the batch")
        if not bool(sel.all()):
            batch = batch.select(torch.nonzero(sel).flatten().tolist())
            noise, tau = noise[sel], tau[sel]
        if backbone_grad:
            kv, mask = self.prefix_kv(batch)
        else:
            with torch.no_grad():
                kv, mask = self.prefix_kv(batch)
            kv = [(k.detach(), v.detach()) for k, v in kv]
        a = batch.actions
        t = tau.to(a.dtype)[:, None, None]
        x_tau = (1 - t) * noise + t * a
        v = self.velocity(x_tau, tau, kv, mask)
        m = batch.action_mask.to(v.dtype)
        err = ((v.float() - (a - noise).float()) ** 2) * m
        return (err.sum(dim=(1, 2)) / m.sum(dim=(1, 2)).clamp_min(1.0)).mean()

    @torch.no_grad()
    def sample_actions(self, batch: Batch, noise: torch.Tensor | None = None, num_steps: int | None = None) -> torch.Tensor:
        """Normalized action chunks (B, H, A) by Euler integration from noise (τ = 0) to τ = 1."""
        steps = num_steps or self.cfg.num_steps
        kv, mask = self.prefix_kv(batch)
        b = len(batch)
        x = noise if noise is not None else torch.randn(b, self.cfg.horizon, self.cfg.action_dim, device=mask.device)
        dt = 1.0 / steps
        for k in range(steps):
            tau = torch.full((b,), k * dt, device=x.device)
            x = x + dt * self.velocity(x, tau, kv, mask).to(x.dtype)
        return x
