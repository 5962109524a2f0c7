"""Our π0.5 against LeRobot's own ``PI05Pytorch`` (`pytest -k 'lerobot and outputs'`).

Both are built at small widths with the same structure (SigLIP tower -> projector -> Gemma decoder,
a Gemma action expert with adaptive RMSNorms, 8 query heads and 1 KV head as in π0.5), LeRobot's
from its own classes on stock transformers. Every parameter of LeRobot's model is drawn at random
(its zero-initialised adaptive norms would otherwise hide the time conditioning), then loaded into
ours through our weight mapping (:func:`~vista_core.learn.model.weights.map_key`). On the same
inputs (two cameras, one of them missing in one sample; prompts of two lengths) we compare, in
float32:

* the prefix's hidden states after each decoder layer and the final norm;
* the action expert's velocity at fixed noise and time, after each expert layer and at its output
  (ours ``v(x, τ)`` is LeRobot's ``-u(x, t = 1 - τ)``: the two conventions of flow time);
* a full 10-step sampled chunk from the same noise.

A mismatch names the first layer that differs. Building LeRobot's model small takes two changes
to its *construction* and none to what it computes: its Gemma size table is given the small
widths (``get_gemma_config``), and its PaliGemma config gets a small SigLIP tower; the projector,
whose output width LeRobot fixes at PaliGemma-3B's 2048, is rebuilt at the small text width.
"""

from __future__ import annotations

import math

import pytest
import torch

from vista_core.learn.batch import Batch
from vista_core.learn.model.backbone import prefix_lm_mask
from vista_core.learn.model.config import ExpertConfig, ModelConfig, TextConfig, VisionConfig
from vista_core.learn.model.vista import VistaModel
from vista_core.learn.model.weights import map_key, pi05_key, to_pi05_state_dict

pi05 = pytest.importorskip("lerobot.policies.pi05.modeling_pi05")
from lerobot.policies.pi05.configuration_pi05 import PI05Config  # noqa: E402
from transformers import PaliGemmaConfig  # noqa: E402
from transformers.models.paligemma.modeling_paligemma import PaliGemmaMultiModalProjector  # noqa: E402

IMAGE, PATCH, VISION_W, VISION_LAYERS, VISION_HEADS = 56, 14, 32, 2, 2
TEXT = dict(width=64, depth=2, mlp_dim=128, num_heads=8, num_kv_heads=1, head_dim=16)
EXPERT = dict(width=48, depth=2, mlp_dim=96, num_heads=8, num_kv_heads=1, head_dim=16)
VOCAB = 257_152  # LeRobot fixes PaliGemma's vocabulary
H, A = 50, 32
ATOL = 2e-5  # float32; measured: prefix 1.9e-6, velocity 9.5e-7, 10-step chunk 2.7e-6 at values of 3-5


def our_config() -> ModelConfig:
    return ModelConfig(
        name="pi05-small",
        vision=VisionConfig(image_size=IMAGE, patch_size=PATCH, hidden_size=VISION_W, intermediate_size=4304,
                            num_layers=VISION_LAYERS, num_heads=VISION_HEADS),
        text=TextConfig(vocab_size=VOCAB, hidden_size=TEXT["width"], intermediate_size=TEXT["mlp_dim"], num_layers=TEXT["depth"],
                        num_heads=TEXT["num_heads"], num_kv_heads=TEXT["num_kv_heads"], head_dim=TEXT["head_dim"]),
        expert=ExpertConfig(hidden_size=EXPERT["width"], intermediate_size=EXPERT["mlp_dim"], num_layers=EXPERT["depth"],
                            num_heads=EXPERT["num_heads"], num_kv_heads=EXPERT["num_kv_heads"], head_dim=EXPERT["head_dim"]),
        horizon=H, action_dim=A, state_dim=32, text_tokenizer="bytes", attn_implementation="eager")


def lerobot_small() -> torch.nn.Module:
    sizes = {"gemma_2b": pi05.GemmaConfig(**TEXT), "gemma_300m": pi05.GemmaConfig(**EXPERT)}

    def small_paligemma():
        return PaliGemmaConfig(vision_config={"model_type": "siglip_vision_model", "hidden_size": VISION_W,
                                              "num_hidden_layers": VISION_LAYERS, "num_attention_heads": VISION_HEADS,
                                              "patch_size": PATCH, "image_size": IMAGE, "vision_use_head": False})

    mapping = {"paligemma": small_paligemma, "gemma": pi05.CONFIG_MAPPING["gemma"]}
    cfg = PI05Config(image_resolution=(IMAGE, IMAGE), chunk_size=H, n_action_steps=H, max_action_dim=A, dtype=torch.float32)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pi05, "get_gemma_config", sizes.__getitem__)
        mp.setattr(pi05, "CONFIG_MAPPING", mapping)
        model = pi05.PI05Pytorch(cfg)
    pg = model.paligemma_with_expert.paligemma.model
    pg.config.vision_config.projection_dim = TEXT["width"]
    pg.multi_modal_projector = PaliGemmaMultiModalProjector(pg.config)
    return model


def randomize(model: torch.nn.Module, seed: int) -> None:
    """Every parameter ~ N(0, 1/fan_in) (matrices) or N(0, 0.1²) (vectors); tied tensors once."""
    g = torch.Generator().manual_seed(seed)
    seen = set()
    with torch.no_grad():
        for _, p in sorted(model.named_parameters(remove_duplicate=True)):
            if id(p) in seen:
                continue
            seen.add(id(p))
            std = 1.0 / math.sqrt(p.shape[-1]) if p.ndim >= 2 else 0.1
            p.copy_(torch.randn(p.shape, generator=g) * std)


def ours_from(state: dict[str, torch.Tensor], own: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """LeRobot's tensors under our names (the keys we have no parameter for dropped)."""
    named = {map_key(k): v for k, v in state.items()}
    return {k: v for k, v in named.items() if k in own}


@pytest.fixture(scope="module")
def models():
    theirs = lerobot_small().eval()
    randomize(theirs, 0)
    # PaliGemma ties its vocabulary head to the token embedding (π0.5 checkpoints hold one tensor
    # under both names; LeRobot copies it across when loading one); LeRobot's rebuilt decoder
    # leaves them as two tensors, so give both the same values, as a checkpoint does
    pg = theirs.paligemma_with_expert.paligemma
    with torch.no_grad():
        pg.lm_head.weight.copy_(pg.model.language_model.embed_tokens.weight)
    state = theirs.state_dict()
    ours = VistaModel(our_config()).eval()
    own = ours.state_dict()
    mapped = ours_from(state, own)
    missing = set(own) - set(mapped)
    assert not missing, sorted(missing)[:5]
    ours.load_state_dict(mapped, strict=True)
    return theirs, ours, state


@pytest.fixture(scope="module")
def inputs():
    return make_inputs()


def make_inputs():
    g = torch.Generator().manual_seed(1)
    b, cams, length = 2, 2, 12
    images = torch.rand(b, cams, 3, IMAGE, IMAGE, generator=g) * 2 - 1
    image_mask = torch.tensor([[True, True], [True, False]])  # sample 1 has no second camera
    tokens = torch.randint(0, 1000, (b, length), generator=g)
    lang_mask = torch.ones(b, length, dtype=torch.bool)
    lang_mask[1, 7:] = False  # sample 1's prompt is 7 tokens, right-padded
    noise = torch.randn(b, H, A, generator=g)
    batch = Batch(images=images, image_mask=image_mask, prompt=[tokens[i][lang_mask[i]] for i in range(b)],
                  target=[torch.zeros(0, dtype=torch.long)] * b, actions=torch.zeros(b, H, A),
                  action_mask=torch.ones(b, H, A, dtype=torch.bool), has_actions=torch.ones(b, dtype=torch.bool),
                  state=torch.zeros(b, 32))
    lr = dict(images=[images[:, j] for j in range(cams)], img_masks=[image_mask[:, j] for j in range(cams)],
              tokens=tokens, masks=lang_mask)
    return batch, lr, noise


def lerobot_prefix(theirs, lr):
    """LeRobot's prefix pass as its ``sample_actions`` runs it: (hidden states per layer, final,
    valid mask, cache)."""
    embs, pad, att = theirs.embed_prefix(lr["images"], lr["img_masks"], lr["tokens"], lr["masks"])
    att2d = pi05.make_att_2d_masks(pad, att)
    pos = torch.cumsum(pad, dim=1) - 1
    lm = theirs.paligemma_with_expert.paligemma.model.language_model
    lm.config._attn_implementation = "eager"
    out = lm.forward(inputs_embeds=embs, attention_mask=theirs._prepare_attention_masks_4d(att2d), position_ids=pos,
                     use_cache=True, output_hidden_states=True)
    return out.hidden_states, out.last_hidden_state, pad, out.past_key_values


def first_difference(pairs: list[tuple[str, torch.Tensor, torch.Tensor]], atol: float) -> str | None:
    for name, a, b in pairs:
        d = (a - b).abs().max().item()
        if not d <= atol:
            return f"{name} differs first (max |Δ| {d:.3g} > {atol:g}, scale {b.abs().max().item():.3g})"
    return None


def valid_rows(h: torch.Tensor, mask: torch.Tensor) -> list[torch.Tensor]:
    return [h[i][mask[i]] for i in range(h.shape[0])]


def test_lerobot_pi05_outputs_prefix_hidden_states_agree(models, inputs):
    theirs, ours, _ = models
    batch, lr, _ = inputs
    with torch.no_grad():
        hs_t, last_t, pad, _ = lerobot_prefix(theirs, lr)
        emb, mask, _ = ours.backbone.embed_sequence(batch.images, batch.image_mask, batch.prompt)
        out = ours.backbone.text_model(inputs_embeds=emb, attention_mask=prefix_lm_mask(mask, mask.sum(1), emb.dtype),
                                       output_hidden_states=True)
    assert [int(m.sum()) for m in pad] == [int(m.sum()) for m in mask] == [2 * 16 + 12, 16 + 7]
    names = ["input embeddings"] + [f"decoder layer {i}" for i in range(TEXT["depth"] - 1)]
    pairs = []
    for name, a, b in zip(names, out.hidden_states, hs_t):  # hidden_states[k]: input of layer k
        for i, (ra, rb) in enumerate(zip(valid_rows(a, mask), valid_rows(b, pad))):
            pairs.append((f"{name} (sample {i})", ra, rb))
    for i, (ra, rb) in enumerate(zip(valid_rows(out.last_hidden_state, mask), valid_rows(last_t, pad))):
        pairs.append((f"last decoder layer + final norm (sample {i})", ra, rb))
    assert (msg := first_difference(pairs, ATOL)) is None, msg


def test_lerobot_pi05_outputs_velocity_field_agrees(models, inputs):
    theirs, ours, _ = models
    batch, lr, noise = inputs
    got, want = {}, {}
    hooks = [layer.register_forward_hook(lambda m, i, o, k=k: got.__setitem__(k, o)) for k, layer in enumerate(ours.expert.layers)]
    hooks += [layer.register_forward_hook(lambda m, i, o, k=k: want.__setitem__(k, o))
              for k, layer in enumerate(theirs.paligemma_with_expert.gemma_expert.model.layers)]
    with torch.no_grad():
        _, _, pad, cache = lerobot_prefix(theirs, lr)  # denoise_step works on a copy of the cache
        kv, mask = ours.prefix_kv(batch)
    try:
        for t in (0.9, 0.37):  # LeRobot's time (1 = noise); ours τ = 1 - t
            with torch.no_grad():
                u = theirs.denoise_step(pad, cache, noise, torch.full((2,), t))
                v = ours.velocity(noise, torch.full((2,), 1.0 - t), kv, mask)
            pairs = [(f"expert layer {k} at t={t}", got[k], want[k]) for k in range(EXPERT["depth"])]
            pairs.append((f"velocity (action_out_proj) at t={t}", v, -u))
            assert (msg := first_difference(pairs, ATOL)) is None, msg
            assert u.abs().max() > 0.1  # a field that is not trivially zero
    finally:
        for h in hooks:
            h.remove()
    # the time conditioning matters: the field at two times differs by far more than the tolerance
    with torch.no_grad():
        d = (ours.velocity(noise, torch.full((2,), 0.1), kv, mask) - ours.velocity(noise, torch.full((2,), 0.63), kv, mask))
    assert d.abs().max() > 1000 * ATOL


def test_lerobot_pi05_outputs_sampled_chunk_agrees(models, inputs):
    theirs, ours, _ = models
    batch, lr, noise = inputs
    with torch.no_grad():
        want = theirs.sample_actions(lr["images"], lr["img_masks"], lr["tokens"], lr["masks"], noise=noise.clone(), num_steps=10)
        got = ours.sample_actions(batch, noise=noise.clone(), num_steps=10)
    assert got.shape == want.shape == (2, H, A)
    assert (msg := first_difference([("10-step chunk", got, want)], ATOL)) is None, msg
    assert (got - noise).abs().max() > 0.1  # the integration moved the chunk


def test_lerobot_pi05_outputs_weight_mapping_round_trips_bit_for_bit(models):
    theirs, ours, state = models
    own = ours.state_dict()
    # LeRobot's layout -> ours -> LeRobot's: every tensor back under its own key, unchanged
    back = to_pi05_state_dict(ours_from(state, own))
    dropped = set(state) - set(back)
    assert dropped == {"paligemma_with_expert.gemma_expert.lm_head.weight"}  # the expert's unused vocabulary head
    assert all(torch.equal(back[k], state[k]) for k in back)
    # ours -> LeRobot's -> ours
    there = to_pi05_state_dict(own)
    assert set(there) <= set(state)
    again = {map_key(k): v for k, v in there.items()}
    assert set(again) == set(own) and all(torch.equal(again[k], own[k]) for k in own)
    # the keys LeRobot's PI05Policy saves (under ``model.``) map the same way
    assert all(map_key("model." + k) == map_key(k) for k in state)
    assert pi05_key("expert.layers.0.input_layernorm.dense.weight") == \
        "paligemma_with_expert.gemma_expert.model.layers.0.input_layernorm.dense.weight"
    # and LeRobot loads ours strictly (its unused expert head aside)
    fresh = lerobot_small()
    result = fresh.load_state_dict(there, strict=False)
    assert list(result.unexpected_keys) == [] and set(result.missing_keys) == dropped
