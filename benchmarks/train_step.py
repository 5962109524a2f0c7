"""Training-step throughput (samples/s): the ``tiny`` preset on CPU and, with a GPU, ``pi05``.

For each preset it times Stage 1 steps (token loss over images + prompt + FAST targets, whole
backbone trainable) and Stage 2 steps (flow loss, frozen backbone, expert trainable) on
synthetic batches of the preset's shapes, with AdamW and gradient clipping as the trainer runs
them. Baseline in the same run: the same samples as B steps of batch 1 with gradient
accumulation (what a naive per-sample loop costs), so the batched figure is judged against it.

``pi05`` (PaliGemma-3B-sized backbone + 300M-sized expert, random init, bf16 autocast) runs only
when CUDA is available; without a GPU it prints that it skipped.

Usage: python benchmarks/train_step.py [--batch 8] [--steps 10] [--pi05-batch 4]
"""

from __future__ import annotations

import argparse
import time

import torch

from vista_core.learn.batch import Batch
from vista_core.learn.model import VistaModel, preset
from vista_core.learn.stages import set_trainable


def synthetic_batch(cfg, b: int, prompt_len: int, target_len: int, device) -> Batch:
    g = torch.Generator().manual_seed(0)
    v = cfg.text.vocab_size
    s = cfg.vision.image_size
    return Batch(images=torch.rand(b, cfg.num_cameras, 3, s, s, generator=g) * 2 - 1,
                 image_mask=torch.ones(b, cfg.num_cameras, dtype=torch.bool),
                 prompt=[torch.randint(4, 255, (prompt_len,), generator=g) for _ in range(b)],
                 target=[torch.randint(v - 1 - cfg.fast_skip - cfg.fast_vocab, v - 1 - cfg.fast_skip, (target_len,), generator=g)
                         for _ in range(b)],
                 actions=torch.randn(b, cfg.horizon, cfg.action_dim, generator=g),
                 action_mask=torch.ones(b, cfg.horizon, cfg.action_dim, dtype=torch.bool),
                 has_actions=torch.ones(b, dtype=torch.bool), state=torch.zeros(b, cfg.state_dim)).to(device)


def time_steps(model, stage: str, batch: Batch, steps: int, accumulate: bool, amp: bool, device) -> float:
    params = set_trainable(model, stage)
    opt = torch.optim.AdamW(params, lr=1e-5, betas=(0.9, 0.95))
    objective = {"stage1": "token", "stage2": "flow"}[stage]
    b = len(batch)
    ctx = torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp)

    def one_step():
        opt.zero_grad(set_to_none=True)
        parts = [batch.select([i]) for i in range(b)] if accumulate else [batch]
        for part in parts:
            noise = torch.randn(len(part), model.cfg.horizon, model.cfg.action_dim, device=device)
            tau = torch.rand(len(part), device=device)
            with ctx:
                loss = model(part, objective, noise, tau) / len(parts)
            loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()

    one_step()  # warm-up (allocator, kernels)
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        one_step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return steps * b / (time.perf_counter() - t0)


def bench(name: str, b: int, steps: int, device, amp: bool, baseline: bool) -> None:
    cfg = preset(name)
    torch.manual_seed(0)
    model = VistaModel(cfg).to(device)
    n = sum(p.numel() for p in model.parameters())
    batch = synthetic_batch(cfg, b, prompt_len=48, target_len=40, device=device)
    print(f"{name}: {n / 1e6:.1f} M parameters, batch {b}, {cfg.num_cameras} x {cfg.vision.image_size} px images, "
          f"H = {cfg.horizon}, on {device}{' (bf16 autocast)' if amp else ''}")
    for stage in ("stage1", "stage2"):
        fast = time_steps(model, stage, batch, steps, accumulate=False, amp=amp, device=device)
        line = f"  {stage}: {fast:8.1f} samples/s"
        if baseline:
            slow = time_steps(model, stage, batch, max(1, steps // 2), accumulate=True, amp=amp, device=device)
            line += f"   per-sample accumulation baseline {slow:8.1f} samples/s   ({fast / slow:.2f}x)"
        print(line)
    if device.type == "cuda":
        print(f"  peak GPU memory {torch.cuda.max_memory_allocated() / 2**30:.1f} GiB")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--pi05-batch", type=int, default=4)
    ap.add_argument("--pi05-steps", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads()))
    bench("tiny", args.batch, args.steps, torch.device("cpu"), amp=False, baseline=True)
    if torch.cuda.is_available():
        try:
            bench("pi05", args.pi05_batch, args.pi05_steps, torch.device("cuda"), amp=True, baseline=False)
        except torch.cuda.OutOfMemoryError as exc:
            print(f"pi05: out of GPU memory at batch {args.pi05_batch}: {str(exc).splitlines()[0]}")
    else:
        print("pi05: skipped (no CUDA device; the 3B-parameter preset is measured on a GPU)")


if __name__ == "__main__":
    main()
