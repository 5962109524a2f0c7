"""Flow-matching action expert (π0.5-style): Gemma-style layers over the H noisy action tokens.

Layer ``l`` of the expert attends to the keys/values of layer ``l`` of the backbone's prefix
(images + prompt, computed once, padded positions masked) concatenated with its own action
tokens' keys/values (bidirectional among the action tokens). Action tokens take rotary positions
``prefix_length + i``. The flow time ``τ`` enters through adaptive RMS norms
(``y = rmsnorm(x) * (1 + scale(τ)) + shift(τ)``, residuals gated by ``gate(τ)``), as in π0.5.

Input ``x_τ`` (B, H, A) in normalized action units, ``τ`` (B,) in [0, 1] (0 = noise, 1 = data);
output the velocity ``v ≈ a - ε`` (B, H, A).

Inside, the layers use π0.5's own convention (openpi, LeRobot): its time ``t = 1 - τ`` (1 = noise)
feeds the sinusoidal embedding, and ``action_out_proj`` predicts ``u = ε - a = -v``. So one set of
weights means the same function here and in LeRobot's ``PI05Pytorch`` (tested against it in
``tests/test_lerobot_pi05_outputs.py``), and π0.5 checkpoints load by renaming keys only.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from vista_core.learn.model.config import ModelConfig


def time_embedding(tau: torch.Tensor, dim: int, min_period: float, max_period: float) -> torch.Tensor:
    """Sinusoidal embedding of a time (B,) -> (B, dim): ``[sin(2π τ / p), cos(2π τ / p)]`` over
    ``dim / 2`` periods ``p`` log-spaced in [min, max] (computed in float64, returned float32)."""
    frac = torch.linspace(0.0, 1.0, dim // 2, device=tau.device, dtype=torch.float64)
    period = min_period * (max_period / min_period) ** frac
    angle = tau.double()[:, None] * (2 * math.pi / period)[None, :]
    return torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1).to(torch.float32)


class AdaRMSNorm(nn.Module):
    def __init__(self, dim: int, cond_dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.dense = nn.Linear(cond_dim, 3 * dim)  # -> scale, shift, gate (π0.5's layout)
        nn.init.zeros_(self.dense.weight)
        with torch.no_grad():
            self.dense.bias.zero_()
            self.dense.bias[2 * dim:] = 1.0  # gate 1 at init: a plain residual block

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(normalized and modulated x, residual gate), both (B, H, dim)."""
        xf = x.float()
        y = xf * torch.rsqrt(xf.pow(2).mean(-1, keepdim=True) + self.eps)
        scale, shift, gate = self.dense(cond).float()[:, None, :].chunk(3, dim=-1)
        return (y * (1 + scale) + shift).to(x.dtype), gate.to(x.dtype)


class ExpertAttention(nn.Module):
    def __init__(self, d: int, heads: int, kv_heads: int, head_dim: int):
        super().__init__()
        self.heads, self.kv_heads, self.head_dim = heads, kv_heads, head_dim
        self.q_proj = nn.Linear(d, heads * head_dim, bias=False)
        self.k_proj = nn.Linear(d, kv_heads * head_dim, bias=False)
        self.v_proj = nn.Linear(d, kv_heads * head_dim, bias=False)
        self.o_proj = nn.Linear(heads * head_dim, d, bias=False)

    def forward(self, x, cos, sin, prefix_k, prefix_v, key_mask):
        from transformers.models.gemma.modeling_gemma import apply_rotary_pos_emb

        b, h, _ = x.shape
        q = self.q_proj(x).view(b, h, self.heads, self.head_dim).transpose(1, 2)
        k = self.k_proj(x).view(b, h, self.kv_heads, self.head_dim).transpose(1, 2)
        v = self.v_proj(x).view(b, h, self.kv_heads, self.head_dim).transpose(1, 2)
        q, k = apply_rotary_pos_emb(q, k, cos, sin)
        k = torch.cat([prefix_k.to(k.dtype), k], dim=2)
        v = torch.cat([prefix_v.to(v.dtype), v], dim=2)
        rep = self.heads // self.kv_heads
        k = k.repeat_interleave(rep, dim=1)
        v = v.repeat_interleave(rep, dim=1)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask[:, None, None, :])
        return self.o_proj(out.transpose(1, 2).reshape(b, h, -1))


class ExpertMLP(nn.Module):
    def __init__(self, d: int, inner: int):
        super().__init__()
        self.gate_proj = nn.Linear(d, inner, bias=False)
        self.up_proj = nn.Linear(d, inner, bias=False)
        self.down_proj = nn.Linear(inner, d, bias=False)

    def forward(self, x):
        return self.down_proj(F.gelu(self.gate_proj(x), approximate="tanh") * self.up_proj(x))


class ExpertLayer(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        e = cfg.expert
        self.input_layernorm = AdaRMSNorm(e.hidden_size, e.hidden_size)
        self.self_attn = ExpertAttention(e.hidden_size, e.num_heads, e.num_kv_heads, e.head_dim)
        self.post_attention_layernorm = AdaRMSNorm(e.hidden_size, e.hidden_size)
        self.mlp = ExpertMLP(e.hidden_size, e.intermediate_size)

    def forward(self, x, cond, cos, sin, prefix_k, prefix_v, key_mask):
        y, gate = self.input_layernorm(x, cond)
        x = x + gate * self.self_attn(y, cos, sin, prefix_k, prefix_v, key_mask)
        y, gate = self.post_attention_layernorm(x, cond)
        return x + gate * self.mlp(y)


class ActionExpert(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        from transformers.models.gemma.modeling_gemma import GemmaRotaryEmbedding
        from transformers import GemmaConfig

        e = cfg.expert
        self.cfg = cfg
        self.action_in_proj = nn.Linear(cfg.action_dim, e.hidden_size)
        self.time_mlp_in = nn.Linear(e.hidden_size, e.hidden_size)
        self.time_mlp_out = nn.Linear(e.hidden_size, e.hidden_size)
        self.layers = nn.ModuleList([ExpertLayer(cfg) for _ in range(e.num_layers)])
        self.norm = AdaRMSNorm(e.hidden_size, e.hidden_size)
        self.action_out_proj = nn.Linear(e.hidden_size, cfg.action_dim)
        rope_cfg = GemmaConfig(head_dim=e.head_dim, hidden_size=e.hidden_size, num_attention_heads=e.num_heads,
                               max_position_embeddings=cfg.text.max_positions, rope_theta=cfg.text.rope_theta)
        self.rotary = GemmaRotaryEmbedding(rope_cfg)
        self.gradient_checkpointing = False  # recompute each layer's activations in backward (memory for time)

    def forward(self, x_tau: torch.Tensor, tau: torch.Tensor, prefix_kv: list[tuple[torch.Tensor, torch.Tensor]],
                prefix_mask: torch.Tensor) -> torch.Tensor:
        """Velocity for ``x_tau`` (B, H, A) at ``tau`` (B,) given the prefix keys/values per layer."""
        e = self.cfg.expert
        b, h, _ = x_tau.shape
        x = self.action_in_proj(x_tau)
        t = 1.0 - tau.to(torch.float32)  # π0.5's time: 1 = noise
        cond = time_embedding(t, e.hidden_size, e.time_min_period, e.time_max_period).to(x.dtype)
        cond = F.silu(self.time_mlp_out(F.silu(self.time_mlp_in(cond))))
        start = prefix_mask.sum(dim=1)  # real prefix length per sample
        pos = start[:, None] + torch.arange(h, device=x.device)[None, :]
        cos, sin = self.rotary(x, pos)
        key_mask = torch.cat([prefix_mask, torch.ones(b, h, dtype=torch.bool, device=x.device)], dim=1)
        for layer, (pk, pv) in zip(self.layers, prefix_kv):
            if self.gradient_checkpointing and self.training and torch.is_grad_enabled():
                from torch.utils.checkpoint import checkpoint

                x = checkpoint(layer, x, cond, cos, sin, pk, pv, key_mask, use_reentrant=False)
            else:
                x = layer(x, cond, cos, sin, pk, pv, key_mask)
        return -self.action_out_proj(self.norm(x, cond)[0])  # v = -u
