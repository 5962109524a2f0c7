"""Training tasks: one run of :func:`vista_core.learn.trainer.train`, here or under Ray Train.

``scale.num_workers = 0`` trains in the task's own process. ``num_workers = N >= 1`` hands the
same function to a Ray Train ``TorchTrainer`` with N workers (DDP over gloo on CPU, NCCL on GPU,
``use_gpu`` from the config), on the Ray cluster at ``scale.ray_address`` or a local one.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from prefect import task
from prefect.cache_policies import NO_CACHE

from vista_core.learn.checkpoint import Registry
from vista_core.learn.config import TrainConfig
from vista_core.learn.trainer import train


def absolute_paths(cfg: TrainConfig) -> TrainConfig:
    """Paths resolved against this process's directory (Ray workers run elsewhere)."""
    d = cfg.model_copy(deep=True)

    def fix(p: str | None) -> str | None:
        return str(Path(p).resolve()) if p else p

    d.registry = fix(d.registry)
    d.weights = fix(d.weights)
    d.data.lerobot, d.data.vqa = fix(d.data.lerobot), fix(d.data.vqa)
    if d.init_from and not d.init_from.startswith("latest:") and ("@" not in d.init_from or Path(d.init_from).exists()):
        d.init_from = fix(d.init_from)
    return d


def _ray_worker_loop(config: dict[str, Any]) -> str | None:
    """One Ray Train worker; rank 0's return value (the summary as JSON) becomes ``Result.return_value``."""
    import ray.train.torch

    cfg = TrainConfig.model_validate(config["cfg"])
    result = train(cfg, device=ray.train.torch.get_device())
    return json.dumps(result) if result is not None else None


def train_with_ray(cfg: TrainConfig) -> dict[str, Any]:
    import ray
    from ray.train import RunConfig, ScalingConfig
    from ray.train.torch import TorchConfig, TorchTrainer

    started = not ray.is_initialized()
    if started:
        env = {k: v for k, v in os.environ.items() if k.startswith(("HF_", "VISTA_", "OMP_", "MKL_"))}
        ray.init(address=cfg.scale.ray_address, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": env} if env else None)
    storage = Path(cfg.registry) / cfg.name / "ray-train"
    trainer = TorchTrainer(
        _ray_worker_loop,
        train_loop_config={"cfg": cfg.model_dump(mode="json")},
        scaling_config=ScalingConfig(num_workers=cfg.scale.num_workers, use_gpu=cfg.scale.use_gpu,
                                     resources_per_worker={"CPU": cfg.scale.cpus_per_worker}),
        torch_config=TorchConfig(backend="nccl" if cfg.scale.use_gpu else "gloo"),
        run_config=RunConfig(name=f"{cfg.stage}-{time.strftime('%Y%m%dT%H%M%S')}", storage_path=str(storage.resolve())),
    )
    try:
        result = trainer.fit()
    finally:
        if started:
            ray.shutdown()
    if result.error is not None:
        raise result.error
    if not result.return_value:
        raise RuntimeError(f"Ray Train finished without a summary from rank 0 (run folder {result.path})")
    return json.loads(result.return_value)


@task(name="train", cache_policy=NO_CACHE)
def run_training(cfg: TrainConfig) -> dict[str, Any]:
    """Train (resume, or re-use a finished run) and return the summary with the registered version."""
    cfg = absolute_paths(cfg)
    if cfg.scale.num_workers == 0:
        result = train(cfg)
        assert result is not None
        return result
    return train_with_ray(cfg)


@task(name="publish-checkpoint", cache_policy=NO_CACHE)
def publish_version(registry: str, name: str, version: int | None) -> dict[str, Any]:
    return Registry(registry).publish(name, version)


@task(name="notify-deployment", cache_policy=NO_CACHE, retries=2, retry_delay_seconds=2)
def notify_deployment(entry: dict[str, Any], name: str, connect: list[str], user: str | None, password: str | None) -> dict[str, Any]:
    from vista_core.deploy.announce import announce_model
    from vista_core.deploy.session import Credentials

    msg = announce_model(entry, name, connect, Credentials(user, password or "") if user else None)
    return {"announced": True, "key": "vista/models/published", "version": msg.version}
