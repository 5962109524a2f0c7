"""Weight layouts checked against the published model definitions (`pytest -k 'learn and layout'`).

The expected tensor names and shapes come from the code itself, built on PyTorch's ``meta``
device (shapes, no memory): transformers' PaliGemma (the PaliGemma-3B configuration that
lerobot's π0.5 builds) and lerobot's ``PaliGemmaWithExpertModel`` plus the projections
``PI05Pytorch`` adds. Our loader's mapping must place every one of those tensors on a parameter of
our ``pi05`` preset with the same shape, and cover every parameter we have.

lerobot 0.7's π0.5 builds the action expert's adaptive RMSNorms itself on stock
transformers (``PiGemmaRMSNorm``: ``dense: Linear(cond_dim, 3 * dim)`` -- scale, shift, gate -- and
no ``weight``), so the layout below is lerobot's as it stands; that the two models also compute the
same function is tested in ``test_lerobot_pi05_outputs.py``.
"""

from __future__ import annotations

import pytest
import torch

from vista_core.learn.model.config import preset
from vista_core.learn.model.vista import VistaModel
from vista_core.learn.model.weights import map_key

pi05 = pytest.importorskip("lerobot.policies.pi05.modeling_pi05")


def ours() -> dict[str, tuple[int, ...]]:
    with torch.device("meta"):
        m = VistaModel(preset("pi05"))
    return {k: tuple(v.shape) for k, v in m.state_dict().items()}


def lerobot_pi05() -> dict[str, tuple[int, ...]]:
    """π0.5's checkpoint keys and shapes, from lerobot's module tree."""
    expert_cfg = pi05.get_gemma_config("gemma_300m")
    with torch.device("meta"):
        pwe = pi05.PaliGemmaWithExpertModel(pi05.get_gemma_config("gemma_2b"), expert_cfg, use_adarms=[False, True],
                                            precision=torch.float32, image_size=224)
        extra = {  # PI05Pytorch.__init__: the projections around the expert
            "action_in_proj": torch.nn.Linear(32, expert_cfg.width), "action_out_proj": torch.nn.Linear(expert_cfg.width, 32),
            "time_mlp_in": torch.nn.Linear(expert_cfg.width, expert_cfg.width),
            "time_mlp_out": torch.nn.Linear(expert_cfg.width, expert_cfg.width)}
    keys = {f"paligemma_with_expert.{k}": tuple(v.shape) for k, v in pwe.state_dict().items()}
    for name, lin in extra.items():
        keys[f"{name}.weight"], keys[f"{name}.bias"] = tuple(lin.weight.shape), tuple(lin.bias.shape)
    # the expert's own vocabulary head is unused in π0.5 (embed_tokens is removed; lm_head is not in the checkpoints)
    keys.pop("paligemma_with_expert.gemma_expert.lm_head.weight", None)
    return keys


def test_learn_layout_lerobot_pi05_expert_norms_are_adaptive():
    w = pi05.get_gemma_config("gemma_300m").width
    keys = lerobot_pi05()
    norm = "paligemma_with_expert.gemma_expert.model.layers.0.input_layernorm"
    assert keys[f"{norm}.dense.weight"] == (3 * w, w) and f"{norm}.weight" not in keys


def test_learn_layout_pi05_checkpoint_covers_every_parameter_with_its_shape():
    mine, theirs = ours(), lerobot_pi05()
    mapped: dict[str, str] = {}
    unplaced, wrong = [], []
    for k, shape in theirs.items():
        name = map_key(k)
        if name is None or name not in mine:
            unplaced.append(k)
        elif mine[name] != shape:
            wrong.append(f"{k}: {shape} vs ours {mine[name]}")
        else:
            mapped[name] = k
    assert not unplaced, unplaced[:10]
    assert not wrong, wrong[:10]
    tied = {"backbone.language_model.lm_head.weight"}  # tied to embed_tokens, as in PaliGemma
    assert set(mine) - set(mapped) <= tied, sorted(set(mine) - set(mapped) - tied)[:10]
    assert len(theirs) > 700


@pytest.mark.parametrize("layout", ["pre-4.52", "4.52+"])
def test_learn_layout_paligemma_3b_checkpoint_covers_the_backbone(layout):
    """transformers' own PaliGemma-3B module tree, under either key layout its versions save."""
    from transformers import PaliGemmaConfig, PaliGemmaForConditionalGeneration

    cfg = PaliGemmaConfig()  # transformers' defaults are PaliGemma-3B (Gemma-2B text, SigLIP So400m/14 vision) ...
    cfg.vision_config.intermediate_size = 4304  # ... except SigLIP's MLP width: 4304 in google/paligemma-3b's config (and lerobot's)
    cfg.vision_config.projection_dim = 2048
    assert (cfg.text_config.hidden_size, cfg.text_config.num_hidden_layers, cfg.vision_config.hidden_size) == (2048, 18, 1152)
    with torch.device("meta"):
        hf = PaliGemmaForConditionalGeneration(cfg)
    keys = {k: tuple(v.shape) for k, v in hf.state_dict().items()}  # transformers >= 4.52: model.* / lm_head.*
    if layout == "pre-4.52":
        keys = {k.replace("model.language_model.", "language_model.model.").replace("model.vision_tower.", "vision_tower.")
                .replace("model.multi_modal_projector.", "multi_modal_projector.").replace("lm_head.", "language_model.lm_head."):
                v for k, v in keys.items()}
    mine = ours()
    backbone = {k: v for k, v in mine.items() if k.startswith("backbone.")}
    got = {}
    for k, shape in keys.items():
        name = map_key(k)
        assert name in backbone, (k, name)
        assert backbone[name] == shape, (k, shape, backbone[name])
        got[name] = k
    assert set(backbone) == set(got)
