"""Training-step throughput (samples/s): the ``tiny`` preset on CPU and, with a GPU, ``pi05``.

For each preset it times Stage 1 steps (token loss over images + prompt + FAST targets, whole
backbone trainable) and Stage 2 steps (flow loss, frozen backbone, expert trainable) on
synthetic batches of the preset's shapes, with AdamW and gradient clipping as the trainer runs
them. Baseline in the same run: the same samples as B steps of batch 1 with gradient
accumulation (what a naive per-sample loop costs), so the batched figure is judged against it.

``--preset pi05`` (PaliGemma-3B-sized backbone + 300M-sized expert, random init): with CUDA, bf16
autocast and gradient checkpointing, for each batch size of ``--pi05-batches`` (default 1, 2, 4, 8,
16, 32): samples/s of Stage 1 and Stage 2 steps and the peak GPU memory, and the latency of one
action chunk at inference (``sample_actions``: prefix + 10 Euler steps, batch 1). Without a GPU
it runs ``pi05-reduced``: the same widths, heads and image size, one layer per stack and a
16,384-token vocabulary (the full one's embedding alone is 0.5 B parameters), in fp32 with
gradient checkpointing, so the code path is exercised on any machine (figures not comparable).

Usage: python benchmarks/train_step.py [--batch 8] [--steps 10] [--preset tiny|pi05] [--pi05-batches 1,2,4]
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


def reduced_pi05():
    """pi05's layer structure and widths, one layer per stack, a 16,384-token vocabulary."""
    cfg = preset("pi05")
    return cfg.model_copy(update={
        "name": "pi05-reduced",
        "vision": cfg.vision.model_copy(update={"num_layers": 1}),
        "text": cfg.text.model_copy(update={"num_layers": 1, "vocab_size": 16_384}),
        "expert": cfg.expert.model_copy(update={"num_layers": 1}),
        "fast_vocab": 1024, "fast_skip": 128}).check()


def chunk_latency_ms(model, cfg, device, amp: bool, repeats: int = 5) -> float:
    """Median wall time of one action chunk at inference (batch 1)."""
    batch = synthetic_batch(cfg, 1, prompt_len=48, target_len=1, device=device)
    model.eval()
    times = []
    ctx = torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp)
    with torch.no_grad(), ctx:
        for k in range(repeats + 1):
            if device.type == "cuda":
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            model.sample_actions(batch)
            if device.type == "cuda":
                torch.cuda.synchronize()
            if k:
                times.append(1000 * (time.perf_counter() - t0))
    model.train()
    return sorted(times)[len(times) // 2]


def bench_pi05(batches: list[int], steps: int, device) -> None:
    cuda = device.type == "cuda"
    cfg = preset("pi05") if cuda else reduced_pi05()
    torch.manual_seed(0)
    model = VistaModel(cfg).to(device)
    model.gradient_checkpointing_enable()
    n = sum(p.numel() for p in model.parameters())
    print(f"{cfg.name}: {n / 1e6:.1f} M parameters, {cfg.num_cameras} x {cfg.vision.image_size} px images, H = {cfg.horizon}, "
          f"on {device} ({'bf16 autocast' if cuda else 'fp32'}, gradient checkpointing)")
    print(f"  one action chunk at inference: {chunk_latency_ms(model, cfg, device, amp=cuda):.1f} ms (batch 1, "
          f"{cfg.num_steps} Euler steps)")
    for b in batches:
        batch = synthetic_batch(cfg, b, prompt_len=48, target_len=40, device=device)
        line = f"  batch {b:3d}:"
        for stage in ("stage1", "stage2"):
            if cuda:
                torch.cuda.reset_peak_memory_stats()
            try:
                rate = time_steps(model, stage, batch, steps, accumulate=False, amp=cuda, device=device)
            except torch.cuda.OutOfMemoryError:
                line += f"  {stage}: out of GPU memory"
                torch.cuda.empty_cache()
                continue
            line += f"  {stage} {rate:8.2f} samples/s"
            if cuda:
                line += f" (peak {torch.cuda.max_memory_allocated() / 2**30:.1f} GiB)"
        print(line, flush=True)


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
    ap.add_argument("--preset", choices=("tiny", "pi05", "all"), default="all")
    ap.add_argument("--pi05-batches", default=None, help="comma-separated batch sizes (default 1,2,4,8,16,32 on a GPU, 1,2 on CPU)")
    ap.add_argument("--pi05-steps", type=int, default=None, help="timed steps per batch size (default 5 on a GPU, 1 on CPU)")
    args = ap.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads()))
    if args.preset in ("tiny", "all"):
        bench("tiny", args.batch, args.steps, torch.device("cpu"), amp=False, baseline=True)
    if args.preset in ("pi05", "all"):
        cuda = torch.cuda.is_available()
        batches = [int(x) for x in (args.pi05_batches or ("1,2,4,8,16,32" if cuda else "1,2")).split(",")]
        bench_pi05(batches, args.pi05_steps or (5 if cuda else 1), torch.device("cuda" if cuda else "cpu"))


if __name__ == "__main__":
    main()
