"""``train_stage1``, ``train_stage2``, ``finetune``: one training run each, as a Prefect flow.

Each takes a config file and/or a parameter mapping (the Prefect UI form) and ``--set``-style
overrides, runs :func:`tasks.train.run_training` (this process, or Ray Train when
``scale.num_workers`` > 0) and returns the summary: stage, steps, first/last loss, the registered
checkpoint and its version. Re-running the same configuration re-uses the finished version;
an interrupted run resumes from its newest step checkpoint.
"""

from __future__ import annotations

from typing import Any

from prefect import flow, get_run_logger
from prefect.artifacts import create_markdown_artifact

from tasks.train import run_training
from vista_core.learn.config import load_config


def _run(stage: str, config: str | None, overrides: list[str] | None, params: dict[str, Any] | None) -> dict[str, Any]:
    cfg = load_config(config, stage, overrides, params)
    log = get_run_logger()
    log.info("%s: %s preset, %d steps, batch %d", stage, cfg.preset, cfg.steps, cfg.batch_size)
    summary = run_training(cfg)
    log.info("%s: loss %.4f -> %.4f, checkpoint %s", stage, summary.get("loss_first") or float("nan"),
             summary.get("loss_last") or float("nan"), summary["checkpoint"])
    rows = "\n".join(f"| {k} | {v} |" for k, v in summary.items())
    create_markdown_artifact(key=f"train-{stage}", markdown=f"## {stage}\n\n| field | value |\n|---|---|\n{rows}\n",
                             description=f"VISTA {stage} run")
    return summary


@flow(name="train_stage1")
def train_stage1(config: str | None = None, overrides: list[str] | None = None, params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Stage 1: autoregressive co-training on UMI-VQA + FAST action tokens."""
    return _run("stage1", config, overrides, params)


@flow(name="train_stage2")
def train_stage2(config: str | None = None, overrides: list[str] | None = None, params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Stage 2: flow-matching action expert on the frozen Stage 1 backbone."""
    return _run("stage2", config, overrides, params)


@flow(name="finetune")
def finetune(config: str | None = None, overrides: list[str] | None = None, params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Fine-tuning of the whole model on a strictly validated export."""
    return _run("finetune", config, overrides, params)


FLOWS = {"stage1": train_stage1, "stage2": train_stage2, "finetune": finetune}
