"""PaliGemma-style backbone: SigLIP vision tower -> linear projector -> Gemma decoder.

Module names follow Hugging Face PaliGemma (``vision_tower``, ``multi_modal_projector.linear``,
``language_model``), so PaliGemma checkpoints load by renaming keys only (:mod:`.weights`).

Sequence layout per sample (right-padded in a batch): the image tokens of each present camera
(``tokens_per_image`` each), then the text tokens. Attention is prefix-LM, as in PaliGemma and
π0-FAST: bidirectional within the prefix (images + prompt), causal over the target tokens after
it, padding masked (:func:`prefix_lm_mask`).
Images are ``float`` in [-1, 1], shape (3, S, S), S = ``vision.image_size``.
"""

from __future__ import annotations

import torch
from torch import nn

from vista_core.learn.model.config import ModelConfig


class Projector(nn.Module):
    def __init__(self, d_in: int, d_out: int):
        super().__init__()
        self.linear = nn.Linear(d_in, d_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(x)


class Backbone(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        from transformers import GemmaConfig, GemmaForCausalLM, SiglipVisionConfig, SiglipVisionModel

        v, t = cfg.vision, cfg.text
        vcfg = SiglipVisionConfig(hidden_size=v.hidden_size, intermediate_size=v.intermediate_size, num_hidden_layers=v.num_layers,
                                  num_attention_heads=v.num_heads, image_size=v.image_size, patch_size=v.patch_size,
                                  vision_use_head=False)  # PaliGemma uses the patch tokens, no pooling head
        tcfg = GemmaConfig(vocab_size=t.vocab_size, hidden_size=t.hidden_size, intermediate_size=t.intermediate_size,
                           num_hidden_layers=t.num_layers, num_attention_heads=t.num_heads, num_key_value_heads=t.num_kv_heads,
                           head_dim=t.head_dim, max_position_embeddings=t.max_positions, rope_theta=t.rope_theta,
                           hidden_activation="gelu_pytorch_tanh")
        for c in (vcfg, tcfg):
            c._attn_implementation = cfg.attn_implementation
        self.cfg = cfg
        self.vision_tower = SiglipVisionModel(vcfg)
        self.multi_modal_projector = Projector(v.hidden_size, t.hidden_size)
        self.language_model = GemmaForCausalLM(tcfg)

    @property
    def text_model(self) -> nn.Module:
        return self.language_model.model

    def embed_images(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S) -> (N, tokens_per_image, d_text): the projected SigLIP patch tokens, unscaled.

        Text tokens enter at ``embed_tokens(id) * sqrt(d)`` (transformers >= 5 scales inside the
        embedding, and the decoder adds no factor of its own), image tokens at the projector's
        output, as in PaliGemma and π0.5. (Under transformers 4 the decoder scaled every input by
        sqrt(d), so images were pre-divided; doing that here would shrink them by sqrt(d).)"""
        feats = self.vision_tower(pixel_values=images).last_hidden_state
        return self.multi_modal_projector(feats)

    def embed_sequence(self, images: torch.Tensor, image_mask: torch.Tensor, tokens: list[torch.Tensor]
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Pack each sample's present images and its text tokens, right-padded.

        ``images`` (B, C, 3, S, S), ``image_mask`` (B, C) bool, ``tokens`` B 1-D id tensors.
        Returns (embeddings (B, L, d), attention mask (B, L) bool, text start index per sample (B,)).
        """
        b, c = image_mask.shape
        flat = images.reshape(b * c, *images.shape[2:])
        present = image_mask.reshape(-1)
        img_emb = torch.zeros(b * c, self.cfg.vision.tokens_per_image, self.cfg.text.hidden_size,
                              dtype=self.multi_modal_projector.linear.weight.dtype, device=images.device)
        if present.any():
            emb = self.embed_images(flat[present])
            img_emb = img_emb.to(emb.dtype)
            img_emb[present] = emb
        img_emb = img_emb.reshape(b, c, -1, img_emb.shape[-1])
        embed = self.text_model.embed_tokens
        rows, starts = [], []
        for i in range(b):
            parts = [img_emb[i, j] for j in range(c) if bool(image_mask[i, j])]
            starts.append(sum(p.shape[0] for p in parts))
            parts.append(embed(tokens[i]).to(img_emb.dtype))
            rows.append(torch.cat(parts, 0))
        length = max(r.shape[0] for r in rows)
        out = img_emb.new_zeros(b, length, img_emb.shape[-1])
        mask = torch.zeros(b, length, dtype=torch.bool, device=images.device)
        for i, r in enumerate(rows):
            out[i, : r.shape[0]] = r
            mask[i, : r.shape[0]] = True
        return out, mask, torch.tensor(starts, device=images.device)

    def hidden(self, embeds: torch.Tensor, mask: torch.Tensor, prefix_len: torch.Tensor | None = None, use_cache: bool = False):
        """Decoder pass with prefix-LM attention; returns the model output (``last_hidden_state``,
        ``past_key_values``). ``prefix_len`` (B,): tokens of each sample's prefix (default: all its
        valid tokens, i.e. the whole sequence is prefix)."""
        if prefix_len is None:
            prefix_len = mask.sum(dim=1)
        attn = prefix_lm_mask(mask, prefix_len, embeds.dtype)
        return self.text_model(inputs_embeds=embeds, attention_mask=attn, use_cache=use_cache)


def prefix_lm_mask(valid: torch.Tensor, prefix_len: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """Additive attention mask (B, 1, L, L): query ``q`` may attend key ``k`` iff ``k`` is a valid
    token and (``k < prefix_len`` or ``k <= q``) -- bidirectional over the prefix, causal after it.
    A padding query attends to itself only (no row is all masked)."""
    b, length = valid.shape
    q = torch.arange(length, device=valid.device)[:, None]
    k = torch.arange(length, device=valid.device)[None, :]
    allowed = ((k <= q)[None] | (k[None] < prefix_len.to(valid.device)[:, None, None])) & valid[:, None, :]
    allowed = allowed | torch.eye(length, dtype=torch.bool, device=valid.device)[None]
    zero = torch.zeros((), dtype=dtype, device=valid.device)
    return torch.where(allowed, zero, torch.finfo(dtype).min)[:, None]
