"""The training loop shared by the three stages, single-process or one rank of a DDP group.

The same function runs in this process (``scale.num_workers = 0``) and inside each Ray Train
worker (``tasks.train`` wraps it in a ``TorchTrainer``): when ``torch.distributed`` is
initialised the model is wrapped in ``DistributedDataParallel`` and rank ``r`` of ``W`` takes
slots ``r, r + W, …`` of each global batch, so W workers with a global batch B compute the same
update as one process with batch B.

Run identity and resumption: a run is identified by :meth:`TrainConfig.run_id` over its config and
the fingerprints of what it reads (:func:`input_fingerprints`); its resume points
are ``REGISTRY/<name>/runs/<run_id>/step-NNNNNNNN``. Starting a run whose resume points exist
continues from the newest one (model, optimizer, step; the data order and the flow noise are pure
functions of (seed, step)); starting a run whose final version is already registered returns that
version without training.

Learning rate at step k (0-based) of K: linear warm-up to ``lr`` over ``warmup_steps``, then
cosine decay to ``lr * min_lr_ratio`` at step K - 1.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from vista_core.learn.checkpoint import Registry, load_checkpoint, load_optimizer, load_preprocessor, save_checkpoint
from vista_core.learn.config import OptimConfig, TrainConfig
from vista_core.progress import progress
from vista_core.learn.data import ActionSource, MixtureSampler, Preprocessor, VQASource, delta_mask_for
from vista_core.learn.fast import FastTokenizer
from vista_core.learn.model import ModelConfig, VistaModel, preset
from vista_core.learn.normalize import QuantileStats
from vista_core.learn.stages import OBJECTIVE, fingerprint, flow_draws, set_trainable

log = logging.getLogger("vista.train")
from vista_core.learn.text import make_text_tokenizer


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def resolve_device(pref: str) -> torch.device:
    if pref == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if pref.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"device {pref!r} requested but CUDA is not available")
    return torch.device(pref)


def current_context(pref: str, device: torch.device | None = None) -> DistContext:
    """This process's rank / world size (from ``torch.distributed`` when initialised) and device."""
    dev = device or resolve_device(pref)
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return DistContext(torch.distributed.get_rank(), torch.distributed.get_world_size(), dev)
    return DistContext(0, 1, dev)


def lr_at(step: int, total: int, o: OptimConfig) -> float:
    warm = min(o.warmup_steps, max(total - 1, 0))
    if warm > 0 and step < warm:
        return o.lr * (step + 1) / warm
    span = max(total - 1 - warm, 1)
    frac = min(max(step - warm, 0) / span, 1.0)
    floor = o.lr * o.min_lr_ratio
    return floor + (o.lr - floor) * 0.5 * (1 + math.cos(math.pi * frac))


def model_config_for(cfg: TrainConfig) -> ModelConfig:
    base = preset(cfg.preset).model_dump()
    for k, v in cfg.model.items():
        base[k] = {**base[k], **v} if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return ModelConfig.model_validate(base).check()


def fit_preprocessor(cfg: TrainConfig, model_cfg: ModelConfig, actions: ActionSource) -> Preprocessor:
    """Delta mask, FAST tokenizer and state statistics fitted on the action dataset."""
    if actions.action_dim > model_cfg.action_dim or actions.state_dim > model_cfg.state_dim:
        raise ValueError(f"dataset state/action ({actions.state_dim}/{actions.action_dim}-D) exceed the model's "
                         f"padded {model_cfg.state_dim}/{model_cfg.action_dim}-D")
    mask = delta_mask_for(actions.action_names, actions.state_dim, actions.action_dim, cfg.delta_actions)
    chunks, states = actions.delta_chunks(mask, cfg.data.fit_chunks, cfg.seed)
    fast = FastTokenizer.fit(chunks, scale=cfg.fast_scale, vocab_size=model_cfg.fast_vocab)
    text = make_text_tokenizer(model_cfg.text_tokenizer, cfg.weights)
    return Preprocessor(model=model_cfg, text=text, fast=fast, state_stats=QuantileStats.fit(states), delta_mask=mask,
                        camera_keys=actions.camera_keys)


def build(cfg: TrainConfig, registry: Registry, resume_from: Path | None = None
          ) -> tuple[VistaModel, Preprocessor, ActionSource, VQASource | None, dict[str, Any]]:
    """Model, preprocessor and data sources for ``cfg`` (from ``init_from`` or fresh). A fresh run
    fits its tokenizer and statistics, unless it resumes: then they are the resume point's."""
    if cfg.data.lerobot is None:
        raise ValueError("data.lerobot is required: the LeRobot dataset to train on")
    init: dict[str, Any] = {}
    if cfg.init_from:
        src = registry.resolve(cfg.init_from, cfg.name)
        model, pre, meta = load_checkpoint(src)
        init = {"init_from": str(src), "parent": meta}
        actions = ActionSource(cfg.data.lerobot, model.cfg.horizon, cache=cfg.data.cache_samples)
        if actions.action_dim != pre.fast.action_dim:
            raise ValueError(f"{cfg.data.lerobot}: {actions.action_dim}-D actions, the checkpoint was trained on {pre.fast.action_dim}-D")
    else:
        model_cfg = model_config_for(cfg)
        torch.manual_seed(cfg.seed)
        model = VistaModel(model_cfg)
        if cfg.weights and resume_from is None:  # a resumed run gets its weights from the resume point
            from vista_core.learn.model.weights import load_pretrained

            report = load_pretrained(model, cfg.weights)
            init = {"weights": cfg.weights, **{k: len(v) for k, v in report.items()}}
        elif cfg.weights:
            init = {"weights": cfg.weights}
        actions = ActionSource(cfg.data.lerobot, model_cfg.horizon, cache=cfg.data.cache_samples)
        pre = load_preprocessor(resume_from, model_cfg) if resume_from else fit_preprocessor(cfg, model_cfg, actions)
    if cfg.stage == "finetune" and cfg.data.require_strict:
        policy = (actions.selection or {}).get("policy")
        if policy != "finetune":
            raise ValueError(f"{cfg.data.lerobot}: fine-tuning wants a strictly validated export (selection policy "
                             f"'finetune', found {policy!r}); export one with `vista export CATALOG --out DIR --policy finetune "
                             "--embodiment ROBOT --threshold T`, or set data.require_strict: false")
    vqa = VQASource(cfg.data.vqa) if cfg.stage == "stage1" and cfg.data.vqa else None
    return model, pre, actions, vqa, init


def _tree_fingerprint(root: Path, patterns: tuple[str, ...], texts: tuple[str, ...]) -> str | None:
    """sha256 over the named small files' bytes and the (path, size) of the bulk files."""
    if not root.exists():
        return None
    h = hashlib.sha256()
    for t in texts:
        f = root / t
        if f.is_file():
            h.update(t.encode() + f.read_bytes())
    for pat in patterns:
        for f in sorted(root.rglob(pat)):
            h.update(f"{f.relative_to(root)}:{f.stat().st_size}".encode())
    return h.hexdigest()[:16]


def input_fingerprints(cfg: TrainConfig, registry: Registry) -> dict[str, Any]:
    """What the run reads besides its config: the datasets, the initial checkpoint, pretrained weights."""
    out: dict[str, Any] = {}
    if cfg.data.lerobot:
        out["lerobot"] = _tree_fingerprint(Path(cfg.data.lerobot), ("*.parquet", "*.mp4"),
                                           ("meta/info.json", "meta/vista_selection.json"))
    if cfg.data.vqa and cfg.stage == "stage1":
        out["vqa"] = _tree_fingerprint(Path(cfg.data.vqa), (), ("manifest.json",))
    if cfg.init_from:
        src = registry.resolve(cfg.init_from, cfg.name)
        out["init"] = json.loads((src / "checkpoint.json").read_text()).get("weights_sha256")
    if cfg.weights:
        out["weights"] = _tree_fingerprint(Path(cfg.weights), ("*.safetensors",), ("config.json",))
    return out


def train(cfg: TrainConfig, *, device: torch.device | None = None,
          on_log: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any] | None:
    """Run (or resume, or return the finished) training of ``cfg``; the summary on rank 0, None elsewhere."""
    ctx = current_context(cfg.device, device)
    registry = Registry(cfg.registry)
    run_id = cfg.run_id(input_fingerprints(cfg, registry))
    done = registry.find(cfg.name, run_id=run_id, step=cfg.steps)
    if done is not None:
        return {**done.get("summary", {}), "checkpoint": done["path"], "version": done["version"], "reused": True} if ctx.is_main else None

    # resume points at or before the requested length (a shorter re-run starts from an earlier one)
    points = [p for p in registry.step_checkpoints(cfg.name, run_id) if int(p.name.split("-")[1]) <= cfg.steps]
    model, pre, actions, vqa, init = build(cfg, registry, points[-1] if points else None)
    objective = OBJECTIVE[cfg.stage]
    trainable = set_trainable(model, cfg.stage)
    before = fingerprint(model.backbone) if cfg.stage == "stage2" and cfg.verify_frozen else None
    model.to(ctx.device)
    opt = torch.optim.AdamW(trainable, lr=cfg.optim.lr, betas=cfg.optim.betas, eps=cfg.optim.eps, weight_decay=cfg.optim.weight_decay)

    start, history, resumed_from = 0, [], None
    if points:
        from safetensors.torch import load_model

        last = points[-1]
        load_model(model, str(last / "model.safetensors"), strict=True)
        model.to(ctx.device)
        load_optimizer(opt, last)
        meta = json.loads((last / "checkpoint.json").read_text())
        start, history, resumed_from = int(meta["step"]), list(meta.get("history", [])), str(last)
        if before is not None:  # the frozen backbone is the one of init_from, which the resume point holds too
            before = fingerprint(model.backbone)

    net: torch.nn.Module = model
    if ctx.world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None)

    ratio = cfg.data.action_ratio if vqa is not None else 1.0
    sampler = MixtureSampler(len(actions), len(vqa) if vqa is not None else 0, ratio, cfg.batch_size, cfg.seed,
                             vqa_order=vqa.order(cfg.seed) if vqa is not None else None)  # VQA rows streamed
    amp = torch.autocast(ctx.device.type, dtype=torch.bfloat16, enabled=cfg.precision == "bf16")
    selection = actions.selection
    run_dir = registry.run_dir(cfg.name, run_id)

    def save_point(step: int) -> Path:
        path = run_dir / f"step-{step:08d}"
        if not path.exists():
            save_checkpoint(path, model, pre, optimizer=opt, train_config=cfg.model_dump(mode="json"), selection=selection,
                            meta={"stage": cfg.stage, "step": step, "run_id": run_id, "name": cfg.name, "history": history, **init},
                            text_tokenizer_src=cfg.weights)
        # keep the newest `keep_checkpoints` at or before this step; points past it belong to a longer
        # run of the same config and stay (a shorter re-run must never delete what it just saved)
        mine = [p for p in registry.step_checkpoints(cfg.name, run_id) if int(p.name.split("-")[1]) <= step]
        for old in mine[:-cfg.keep_checkpoints]:
            shutil.rmtree(old, ignore_errors=True)
        return path

    model.train()
    if cfg.stage == "stage2":
        model.backbone.eval()
    t0, samples = time.perf_counter(), 0
    steps = range(start, cfg.steps)
    bar = progress(steps, total=cfg.steps, desc=cfg.stage, unit="step", initial=start) if ctx.is_main else steps
    for step in bar:
        lr = lr_at(step, cfg.steps, cfg.optim)
        for g in opt.param_groups:
            g["lr"] = lr
        slots = sampler.indices(step)[ctx.rank::ctx.world]
        items = [pre.action_sample(actions[i], with_target=objective != "flow") if kind == "action" else pre.vqa_sample(vqa[i])
                 for kind, i in slots]
        batch = pre.collate(items).to(ctx.device)
        noise = tau = None
        if objective != "token":
            noise, tau = flow_draws(cfg.seed, step, ctx.rank, len(batch), model.cfg.horizon, model.cfg.action_dim)
            noise, tau = noise.to(ctx.device), tau.to(ctx.device)
        with amp:
            loss = net(batch, objective, noise, tau, cfg.finetune_token_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = float(torch.nn.utils.clip_grad_norm_(trainable, cfg.optim.grad_clip))
        opt.step()
        value = loss.detach().float()
        if ctx.world > 1:
            torch.distributed.all_reduce(value)
            value = value / ctx.world
        history.append([step, float(value)])
        samples += len(batch) * ctx.world
        if hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{float(value):.4f}", refresh=False)
        if step % cfg.log_every == 0 or step == cfg.steps - 1:
            if on_log is not None:
                on_log({"step": step, "loss": float(value), "lr": lr, "grad_norm": grad_norm})
            if ctx.is_main:
                spent = time.perf_counter() - t0
                rate = (step + 1 - start) / spent if spent > 0 else 0.0
                eta = (cfg.steps - step - 1) / rate if rate > 0 else float("nan")
                log.info("%s %s step %d/%d  loss %.4f  lr %.2e  grad norm %.2f  %.1f samples/s  ETA %.0f s", cfg.name, cfg.stage,
                         step + 1, cfg.steps, float(value), lr, grad_norm, samples / spent if spent > 0 else 0.0, eta)
        if ctx.is_main and (step + 1) % cfg.checkpoint_every == 0 and step + 1 < cfg.steps:
            save_point(step + 1)
        if ctx.world > 1 and (step + 1) % cfg.checkpoint_every == 0:
            torch.distributed.barrier()
    elapsed = time.perf_counter() - t0

    unchanged = None
    if before is not None:
        unchanged = fingerprint(model.backbone) == before
        if not unchanged:
            raise RuntimeError("stage 2 changed the frozen backbone")
    if not ctx.is_main:
        if ctx.world > 1:
            torch.distributed.barrier()
        return None
    final = save_point(cfg.steps)
    write_loss_curve(history, final, f"{cfg.name} {cfg.stage}")
    losses = [v for _, v in history]
    summary = {"stage": cfg.stage, "steps": cfg.steps, "loss_first": losses[0] if losses else None,
               "loss_last": losses[-1] if losses else None, "loss_first10": float(np.mean(losses[:10])) if losses else None,
               "loss_last10": float(np.mean(losses[-10:])) if losses else None, "run_id": run_id, "resumed_from": resumed_from,
               "steps_this_run": cfg.steps - start, "seconds": elapsed, "samples_per_s": samples / elapsed if elapsed > 0 else None,
               "workers": ctx.world, "device": str(ctx.device), "backbone_unchanged": unchanged}
    entry = registry.register(cfg.name, final, {"stage": cfg.stage, "step": cfg.steps, "run_id": run_id, "summary": summary})
    if ctx.world > 1:
        torch.distributed.barrier()
    return {**summary, "checkpoint": entry["path"], "version": entry["version"], "reused": False}


def write_loss_curve(history: list[list[float]], folder: Path, title: str) -> tuple[Path, Path | None]:
    """``folder/loss.csv`` (step, loss: every step of the run, resumed steps included) and
    ``folder/loss.png`` (the curve, with a 25-step running mean); the PNG is skipped without matplotlib."""
    csv = folder / "loss.csv"
    csv.write_text("step,loss\n" + "".join(f"{int(s)},{v:.6g}\n" for s, v in history))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return csv, None
    png = folder / "loss.png"
    steps = np.array([h[0] for h in history], float)
    loss = np.array([h[1] for h in history], float)
    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    if len(loss):
        ax.plot(steps, loss, lw=0.8, alpha=0.5, label="loss")
        k = min(25, len(loss))
        ax.plot(steps[k - 1:], np.convolve(loss, np.ones(k) / k, mode="valid"), lw=1.6, label=f"mean of {k}")
        ax.legend()
    ax.set(xlabel="step", ylabel="loss", title=title)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return csv, png
