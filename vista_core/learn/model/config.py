"""Model configuration and the ``tiny`` / ``pi05`` presets.

Sizes (``pi05``, as in π0.5 / PaliGemma-3B): SigLIP So400m/14 at 224 px (256 tokens per image,
width 1152, 27 layers), Gemma-2B decoder (width 2048, 18 layers, 8 query heads, 1 KV head,
head dim 256, vocabulary 257,152), Gemma-300M-sized action expert (width 1024, 18 layers, same
heads), chunk H = 50, state/action padded to 32-D, state in 256 bins, FAST vocabulary 1024 in
the vocabulary's tail, 10 Euler steps. ``tiny`` keeps the structure at a size that trains on a
CPU in seconds (random init, byte-level text tokenizer).

The expert attends to the backbone's per-layer keys/values, so it must have the backbone's
number of layers, KV heads and head dimension (checked in :meth:`ModelConfig.check`).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field


class VisionConfig(BaseModel):
    image_size: int = 224
    patch_size: int = 14
    hidden_size: int = 1152
    intermediate_size: int = 4304
    num_layers: int = 27
    num_heads: int = 16

    @property
    def tokens_per_image(self) -> int:
        return (self.image_size // self.patch_size) ** 2


class TextConfig(BaseModel):
    vocab_size: int = 257_152
    hidden_size: int = 2048
    intermediate_size: int = 16_384
    num_layers: int = 18
    num_heads: int = 8
    num_kv_heads: int = 1
    head_dim: int = 256
    max_positions: int = 8192
    rope_theta: float = 10_000.0


class ExpertConfig(BaseModel):
    hidden_size: int = 1024
    intermediate_size: int = 4096
    num_layers: int = 18
    num_heads: int = 8
    num_kv_heads: int = 1
    head_dim: int = 256
    time_min_period: float = 4e-3
    time_max_period: float = 4.0


class ModelConfig(BaseModel):
    """Everything that fixes the tensor shapes of a :class:`~vista_core.learn.model.vista.VistaModel`."""

    name: str = "pi05"
    vision: VisionConfig = Field(default_factory=VisionConfig)
    text: TextConfig = Field(default_factory=TextConfig)
    expert: ExpertConfig = Field(default_factory=ExpertConfig)
    num_cameras: int = 2
    horizon: int = Field(50, ge=1, description="action chunk length H (steps)")
    action_dim: int = Field(32, ge=1, description="padded action dimension")
    state_dim: int = Field(32, ge=1, description="padded state dimension")
    state_bins: int = 256
    fast_vocab: int = 1024
    fast_skip: int = Field(128, ge=0, description="vocabulary tail entries left alone before the FAST ids")
    text_tokenizer: Literal["bytes", "pretrained"] = "pretrained"
    max_text_tokens: int = Field(256, description="prompt + target tokens kept per sample (longer is truncated)")
    num_steps: int = Field(10, ge=1, description="Euler steps at inference")
    attn_implementation: Literal["eager", "sdpa"] = "sdpa"

    def check(self) -> "ModelConfig":
        e, t = self.expert, self.text
        if (e.num_layers, e.num_kv_heads, e.head_dim) != (t.num_layers, t.num_kv_heads, t.head_dim):
            raise ValueError("the action expert must match the backbone's layers, KV heads and head dim "
                             f"(expert {e.num_layers}/{e.num_kv_heads}/{e.head_dim}, backbone {t.num_layers}/{t.num_kv_heads}/{t.head_dim})")
        if self.fast_vocab + self.fast_skip >= t.vocab_size:
            raise ValueError("FAST ids do not fit in the vocabulary's tail")
        return self


def preset(name: str) -> ModelConfig:
    """``tiny`` or ``pi05``."""
    if name == "pi05":
        return ModelConfig().check()
    if name == "tiny":
        # byte tokenizer: 4 specials + 256 bytes, then the FAST block (skip 0)
        return ModelConfig(
            name="tiny",
            vision=VisionConfig(image_size=32, patch_size=8, hidden_size=32, intermediate_size=64, num_layers=2, num_heads=2),
            text=TextConfig(vocab_size=260 + 256, hidden_size=64, intermediate_size=128, num_layers=2, num_heads=4,
                            num_kv_heads=1, head_dim=16, max_positions=1024),
            expert=ExpertConfig(hidden_size=48, intermediate_size=96, num_layers=2, num_heads=4, num_kv_heads=1, head_dim=16),
            horizon=16, action_dim=32, state_dim=32, fast_vocab=256, fast_skip=0, text_tokenizer="bytes",
            max_text_tokens=160,
        ).check()
    raise ValueError(f"unknown model preset {name!r} (known: tiny, pi05)")
