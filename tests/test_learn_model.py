"""The tiny VISTA model: shapes, known-answer losses, inference units, frozen backbone, weight loading."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from vista_core.learn.batch import Batch
from vista_core.learn.model import VistaModel, preset
from vista_core.learn.model.weights import load_pretrained
from vista_core.learn.stages import set_trainable


def batch(b: int = 3, with_second_camera: bool = True, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    cfg = preset("tiny")
    mask = torch.ones(b, 2, dtype=torch.bool)
    if not with_second_camera:
        mask[:, 1] = False
    return Batch(images=torch.rand(b, 2, 3, 32, 32, generator=g) * 2 - 1, image_mask=mask,
                 prompt=[torch.randint(4, 260, (5 + 3 * i,), generator=g) for i in range(b)],
                 target=[torch.randint(260, 516, (4 + i,), generator=g) for i in range(b)],
                 actions=torch.randn(b, cfg.horizon, cfg.action_dim, generator=g),
                 action_mask=torch.ones(b, cfg.horizon, cfg.action_dim, dtype=torch.bool),
                 has_actions=torch.ones(b, dtype=torch.bool), state=torch.zeros(b, cfg.state_dim))


@pytest.fixture()
def model() -> VistaModel:
    torch.manual_seed(0)
    return VistaModel(preset("tiny"))


def test_presets_are_consistent():
    tiny, big = preset("tiny"), preset("pi05")
    assert (big.horizon, big.action_dim, big.state_bins, big.num_steps) == (50, 32, 256, 10)
    assert big.vision.tokens_per_image == 256 and big.text.vocab_size == 257_152 and big.expert.hidden_size == 1024
    assert tiny.text.vocab_size == 260 + tiny.fast_vocab
    with pytest.raises(ValueError, match="unknown model preset"):
        preset("huge")


def test_token_loss_at_init_is_near_uniform(model):
    # a freshly initialised head spreads its mass: cross-entropy close to ln(vocab)
    loss = model.token_loss(batch()).item()
    assert abs(loss - math.log(preset("tiny").text.vocab_size)) < 0.5


def test_token_loss_is_a_per_sample_mean(model):
    b = batch(2)
    per = [model.token_loss(b.select([i])).item() for i in range(2)]
    assert model.token_loss(b).item() == pytest.approx(np.mean(per), rel=1e-5)


def test_missing_camera_changes_nothing_but_the_prefix(model):
    b = batch(2, with_second_camera=False)
    assert torch.isfinite(model.token_loss(b))
    assert model.sample_actions(b).shape == (2, 16, 32)


def test_inference_is_ten_euler_steps(model):
    b = batch(2)
    noise = torch.randn(2, 16, 32)
    calls = []
    orig = model.velocity

    def spy(x, tau, kv, mask):
        calls.append(float(tau[0]))
        return orig(x, tau, kv, mask)

    model.velocity = spy
    out = model.sample_actions(b, noise=noise)
    assert out.shape == (2, 16, 32)
    assert calls == pytest.approx([k / 10 for k in range(10)])
    # zero velocity: Euler integration leaves the noise where it is
    with torch.no_grad():
        model.expert.action_out_proj.weight.zero_()
        model.expert.action_out_proj.bias.zero_()
    model.velocity = orig
    torch.testing.assert_close(model.sample_actions(b, noise=noise), noise)


def test_flow_loss_known_answer_with_zero_velocity(model):
    # v == 0  =>  loss = mean over samples of mean((a - eps)^2)
    with torch.no_grad():
        model.expert.action_out_proj.weight.zero_()
        model.expert.action_out_proj.bias.zero_()
    b = batch(2)
    noise = torch.randn(2, 16, 32)
    loss = model.flow_loss(b, noise, torch.rand(2)).item()
    assert loss == pytest.approx(float(((b.actions - noise) ** 2).mean()), rel=1e-5)


def test_stage2_gradients_never_reach_the_backbone(model):
    set_trainable(model, "stage2")
    loss = model(batch(), "flow", torch.randn(3, 16, 32), torch.rand(3))
    loss.backward()
    assert all(p.grad is None for p in model.backbone.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.expert.parameters())


def test_pi05_layout_weights_load_by_name(model, tmp_path):
    """π0.5-style (openpi / LeRobot) key layout -> our names; built here, as no real checkpoint can be."""
    from safetensors.torch import save_file

    sd = {k: v.clone() for k, v in model.state_dict().items() if k != "backbone.language_model.lm_head.weight"}
    renamed = {}
    for k, v in sd.items():
        if k.startswith("backbone.language_model.model."):
            nk = "paligemma_with_expert.paligemma.model.language_model." + k[len("backbone.language_model.model."):]
        elif k.startswith("backbone."):
            nk = "paligemma_with_expert.paligemma.model." + k[len("backbone."):]
        elif k.startswith("expert.layers.") or k.startswith("expert.norm."):
            nk = "paligemma_with_expert.gemma_expert.model." + k[len("expert."):]
        else:
            nk = k[len("expert."):]
        renamed[nk] = v
    renamed["paligemma_with_expert.paligemma.model.some_other_head.weight"] = torch.zeros(3)
    renamed["action_in_proj.weight"] = torch.zeros(7, 7)  # wrong shape: reported, not loaded
    save_file(renamed, str(tmp_path / "model.safetensors"))
    torch.manual_seed(123)
    other = VistaModel(preset("tiny"))
    report = load_pretrained(other, tmp_path)
    assert report["unexpected"] == ["paligemma_with_expert.paligemma.model.some_other_head.weight"]
    assert len(report["mismatched"]) == 1 and report["mismatched"][0].startswith("action_in_proj.weight")
    assert report["missing"] == ["expert.action_in_proj.weight"]
    mine = other.state_dict()
    for k, v in sd.items():
        if k != "expert.action_in_proj.weight":
            assert torch.equal(mine[k], v), k


def test_pi05_preset_has_paligemma_3b_sizes():
    with torch.device("meta"):  # shapes only, no memory
        m = VistaModel(preset("pi05"))
    backbone = sum(p.numel() for p in m.backbone.parameters())
    expert_core = sum(p.numel() for n, p in m.expert.named_parameters() if "layernorm" not in n and not n.startswith("norm."))
    assert 2.90e9 < backbone < 2.95e9  # PaliGemma-3B: 2.92 B
    assert 0.30e9 < expert_core < 0.33e9  # Gemma-300M-sized layers (+ the adaptive-norm projections)


@pytest.mark.parametrize("impl", ["sdpa", "eager"])
def test_prefix_lm_attention_bidirectional_prefix_causal_targets_padding_masked(impl):
    """Positions 0..4 are the prefix (images + prompt), 5..7 the targets, 8..9 padding."""
    torch.manual_seed(0)
    cfg = preset("tiny").model_copy(update={"attn_implementation": impl})
    backbone = VistaModel(cfg).backbone.eval()
    d = cfg.text.hidden_size
    emb = torch.randn(1, 10, d)
    valid = torch.tensor([[True] * 8 + [False] * 2])
    prefix = torch.tensor([5])

    def run(x: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return backbone.hidden(x, valid, prefix).last_hidden_state[0]

    base = run(emb)
    later_prefix = emb.clone()
    later_prefix[0, 4] += 1.0
    out = run(later_prefix)
    assert (out[0] - base[0]).abs().max() > 1e-4  # an earlier prefix token sees a later one
    target = emb.clone()
    target[0, 6] += 1.0
    out = run(target)
    assert torch.equal(out[:6], base[:6])  # no earlier position sees a target token
    assert (out[7] - base[7]).abs().max() > 1e-4  # a later target does
    pad = emb.clone()
    pad[0, 8:] = torch.randn(2, d) * 100
    assert torch.equal(run(pad)[:8], base[:8])  # padding is invisible


def test_learn_gradient_checkpointing_gives_the_same_loss_and_gradients():
    """The GPU path trains pi05 with gradient checkpointing: it must change memory, not results."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from train_step import synthetic_batch

    torch.manual_seed(0)
    cfg = preset("tiny")
    m = VistaModel(cfg).train()
    batch = synthetic_batch(cfg, 2, 10, 8, torch.device("cpu"))
    noise, tau = torch.randn(2, cfg.horizon, cfg.action_dim), torch.rand(2)

    def run(objective):
        m.zero_grad(set_to_none=True)
        loss = m(batch, objective, noise, tau)
        loss.backward()
        return float(loss), [p.grad.clone() for p in m.parameters() if p.grad is not None]

    plain = {o: run(o) for o in ("token", "flow")}
    m.gradient_checkpointing_enable()
    for o, (loss, grads) in plain.items():
        loss2, grads2 = run(o)
        assert loss2 == loss and len(grads2) == len(grads) and all(torch.equal(a, b) for a, b in zip(grads, grads2)), o


@pytest.mark.slow
def test_learn_train_step_benchmark_exercises_the_pi05_path_on_cpu():
    """`benchmarks/train_step.py --preset pi05` without a GPU runs the reduced pi05-shaped model
    (same widths, one layer per stack) through the GPU path's code: gradient checkpointing, Stage
    1 and Stage 2 steps, and one action chunk's inference latency."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, str(root / "benchmarks" / "train_step.py"), "--preset", "pi05", "--pi05-batches", "1"],
                          capture_output=True, text=True, timeout=900, cwd=root)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout
    assert "pi05-reduced:" in out and "gradient checkpointing" in out and "2 x 224 px images" in out
    import re

    assert float(re.search(r"one action chunk at inference: ([\d.]+) ms", out).group(1)) > 0
    rates = re.findall(r"stage[12]\s+([\d.]+) samples/s", out)
    assert len(rates) == 2 and all(float(r) > 0 for r in rates)
