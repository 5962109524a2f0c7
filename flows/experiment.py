"""``score_controlled``: the paper's closed loop -- train the same model on the N lowest-S, the N
highest-S and two random N-episode subsets of a scored catalog (one robot), roll each policy out
in closed loop on that robot's simulated embodiment from held-out starts, and report whether the
high-S policy asks for executable motions where the low-S one does not (the random pair being the
negative control). See :mod:`vista_core.experiment`.

Every subset is trained ``replicates`` times (the unit of the intervals: a training run; see
:mod:`vista_core.experiment.measures`). The exports, the training runs and the rollouts fan out as
tasks on the task runner (a local Ray by default on a machine with more than one CPU: each worker
runs one export, training run or rollout set, torch on one thread).

Layout of ``out``: ``data/<subset>`` (LeRobot exports; ``data/<subset>.<r>`` for a subset drawn
afresh per replicate), ``registry`` (the training runs, ``score-controlled-<subset>-r<r>``),
``rollouts`` (per-policy rollout measures), ``report.html`` and ``summary.json``. Every stage is
re-used on a re-run with the same inputs, so an interrupted experiment resumes.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any, Literal

from prefect import flow, get_run_logger
from prefect.context import FlowRunContext
from prefect.runtime import flow_run
from pydantic import BaseModel, Field

from flows.forms import installed_robots
from flows.params import arguments, takes
from flows.runners import make_runner
from tasks.experiment import choose_subsets, cross_embodiment, export_subset, heldout_starts, rollouts, train_subset
from vista_core.experiment.subsets import SUBSETS


class ScoreControlledParameters(BaseModel):
    """Every setting of one score-controlled experiment."""

    catalog: str = Field(description="a scored catalog (folder or s3:// URI)")
    out: str = Field(description="the experiment's folder (exports, training runs, rollouts, report)")
    embodiment: str = Field("rm75", description="the robot whose S selects the subsets and whose simulation runs the policies")
    n: int = Field(50, ge=1, le=100_000, description="episodes per subset (the paper: 50)")
    rollouts: int = Field(20, ge=2, le=10_000, description="closed-loop rollouts per policy, one per held-out episode")
    seed: int = Field(0, ge=0, description="subsets, initial weights, training batches and rollout noise")
    replicates: int = Field(3, ge=1, le=100, description="training runs per subset (the random subsets drawn afresh in each); "
                            "the intervals are over them (1: over one policy's rollouts only)")
    preset: Literal["tiny", "pi05"] = Field("tiny", description="model size: tiny (CPU) or pi05 (GPU, with --weights)")
    weights: str | None = Field(None, description="pi05: PaliGemma / pi0.5 weights folder")
    steps: int = Field(400, ge=1, le=10_000_000, description="training steps, the same for every subset")
    batch_size: int = Field(16, ge=1, le=4096)
    lr: float | None = Field(None, gt=0, le=1, description="peak learning rate (default: 1e-3 tiny, 5e-5 pi05)")
    device: str = Field("cpu", description="cpu | cuda | auto")
    fps: int = Field(30, gt=0, le=1000, description="export rate = control rate of the rollouts (Hz)")
    rollout_s: float = Field(6.0, gt=0, le=600, description="length of each rollout (s)")
    replan_every: int = Field(3, ge=1, le=1000, description="control ticks between policy calls (ACT ensembling between)")
    other_robots: list[str] | None = Field(None, description="robots to re-score the low and high subsets on (default: every other installed)")
    runner: Literal["auto", "ray", "local"] = Field("auto", description="auto: a local Ray with more than one CPU, else this process")
    ray_address: str = Field("", description="Ray cluster address; empty = a local Ray")
    ray_num_cpus: int | None = Field(None, ge=1, description="CPUs for a local Ray (default: all)")


@flow(name="score_controlled")
@takes(ScoreControlledParameters)
def score_controlled(params: ScoreControlledParameters) -> dict[str, Any]:
    """Does selecting by S make the trained policy executable? (the paper's score-controlled experiment)"""
    return _run(params)


def run_score_controlled(params: ScoreControlledParameters) -> dict[str, Any]:
    return score_controlled(**arguments(params))


def replicate_seed(seed: int, r: int) -> int:
    """The training seed of replicate ``r`` (initial weights and batches; the same for every subset)."""
    return seed + 7919 * r


def train_config(params: ScoreControlledParameters, subset: str, dataset: str, r: int = 0) -> dict[str, Any]:
    """One subset's training run in replicate ``r``: fine-tuning (every parameter trains) from the
    replicate's initial weights (a fresh model drawn from its seed, or ``weights``), the same
    steps, batch and schedule for every subset."""
    lr = params.lr or (1e-3 if params.preset == "tiny" else 5e-5)
    out = Path(params.out).resolve()
    return {"stage": "finetune", "name": f"score-controlled-{subset}-r{r}", "registry": str(out / "registry"),
            "preset": params.preset, "weights": params.weights, "seed": replicate_seed(params.seed, r), "steps": params.steps,
            "batch_size": params.batch_size,
            "device": params.device, "checkpoint_every": params.steps, "log_every": max(1, params.steps // 4),
            "data": {"lerobot": dataset, "require_strict": False, "cache_samples": True},
            "optim": {"lr": lr, "warmup_steps": min(100, max(1, params.steps // 20))}}


def _runner(params: ScoreControlledParameters) -> tuple[str, Any]:
    kind = params.runner
    if kind == "auto":
        kind = "ray" if params.ray_address or params.ray_num_cpus or (os.cpu_count() or 1) > 1 else "local"
    return kind, make_runner(kind, params.ray_address, params.ray_num_cpus)


def _run(params: ScoreControlledParameters) -> dict[str, Any]:
    from vista_core.experiment.measures import summarise, verdict
    from vista_core.experiment.report import write_report

    log = get_run_logger()
    run_id = str(flow_run.get_id() or uuid.uuid4())
    out = Path(params.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    k = params.replicates
    sp, sv = choose_subsets(params.catalog, params.embodiment, params.n, params.rollouts, params.seed, k)
    log.info("subsets on %s (score version %s): %s; %d held out; %d replicates", params.embodiment, sv,
             ", ".join(f"{name} {len(v)}" for name, v in sp.subsets.items()), len(sp.heldout), k)
    starts = heldout_starts(sp.heldout)
    ticks = max(2, int(round(params.rollout_s * params.fps)))
    kind, runner = _runner(params)
    arms = [(name, r) for r in range(k) for name in SUBSETS]
    with runner, FlowRunContext.get().model_copy(update={"task_runner": runner}):
        # the distinct training sets: low and high once, the random subsets once per replicate
        folders: dict[tuple[str, int], str] = {}
        exports: dict[str, Any] = {}
        for name, r in arms:
            sel = sp.draws[name][r]
            fixed = all(d is sp.draws[name][0] for d in sp.draws[name])
            folder = str(out / "data" / (name if fixed else f"{name}.{r}"))
            folders[name, r] = folder
            if folder not in exports:
                record = {"selection_id": f"{run_id}-{name}" + ("" if fixed else f"-r{r}"), "policy": f"score-controlled:{name}",
                          "embodiment": params.embodiment, "score_version": sv, "catalog": params.catalog, "score": "S",
                          "threshold": None, "episodes": [{"episode_id": s.episode_id, "content_hash": s.content_hash,
                                                           "score": s.score} for s in sel]}
                exports[folder] = export_subset.submit(sel, folder, params.fps, record)
        datasets = {f: fut.result() for f, fut in _completed(exports, "exports", "dataset")}
        runs = {arm: train_subset.submit(train_config(params, arm[0], datasets[folders[arm]], arm[1])) for arm in arms}
        trained: dict[str, list[dict[str, Any]]] = {name: [{} for _ in range(k)] for name in SUBSETS}
        for (name, r), fut in _completed(runs, "training runs", "run"):
            summary = fut.result()
            trained[name][r] = {"seed": replicate_seed(params.seed, r), "dataset": folders[name, r],
                                **{key: summary.get(key) for key in ("checkpoint", "version", "steps", "loss_first", "loss_last",
                                                                     "reused")}}
            log.info("%s replicate %d: trained %s steps, loss %.4f -> %.4f", name, r, summary.get("steps"),
                     summary.get("loss_first") or float("nan"), summary.get("loss_last") or float("nan"))
        rolls = {(name, r): rollouts.submit(trained[name][r]["checkpoint"], params.embodiment, starts, fps=params.fps, ticks=ticks,
                                            replan=params.replan_every, seed=params.seed, device=params.device,
                                            cache_dir=str(out / "rollouts"), label=f"{name}-r{r}")
                 for name, r in arms}
        per: dict[str, list[list[dict[str, Any]]]] = {name: [[] for _ in range(k)] for name in SUBSETS}
        for (name, r), fut in _completed(rolls, "rollout sets", "policy"):
            per[name][r] = fut.result()
    result = summarise(per, seed=params.seed)
    others = params.other_robots if params.other_robots is not None else [r for r in installed_robots() if r != params.embodiment]
    cross = cross_embodiment(params.catalog, sv, {name: sp.subsets[name] for name in ("low", "high")}, others) if others else {}
    summary = {"verdict": verdict(result), "parameters": params.model_dump(mode="json"), "score_version": sv,
               "run_id": run_id, "runner": kind, "rollouts_per_policy": len(starts), "ticks_per_rollout": ticks,
               "heldout": [s.episode_id for s in sp.heldout],
               "subsets": {name: _subset_info(sp.draws[name]) for name in SUBSETS}, "training": trained,
               "result": result, "rollouts": per, "cross_embodiment": cross}
    page, js = write_report(summary, out)
    summary["report"], summary["summary_json"] = str(page), str(js)
    _artifacts(summary)
    log.info("score-controlled: %s", summary["verdict"])
    return summary


def _completed(futures: dict[Any, Any], desc: str, unit: str):
    """(key, future) as each of ``futures`` finishes, behind one progress bar."""
    from prefect.futures import as_completed

    from vista_core.progress import progress

    key = {id(f): k for k, f in futures.items()}
    for fut in progress(as_completed(list(futures.values())), total=len(futures), desc=desc, unit=unit):
        yield key[id(fut)], fut


def _subset_info(draws) -> dict[str, Any]:
    """What a subset trains on in each replicate: its episodes, their S, and by ground truth what
    was done to them (``truth_replicates``: counts per training set; ``truth``: their mean)."""
    from vista_core.synth.truth import load_truth

    per: list[dict[str, int]] = []
    for sel in draws:
        kinds: dict[str, int] = {}
        for s in sel:
            t = load_truth(s.source, s.episode_id) or {}
            kind = (t.get("strain") or {}).get("kind")
            if kind:
                kinds[kind] = kinds.get(kind, 0) + 1
        per.append(kinds)
    names = sorted({k for c in per for k in c})
    scores = [s.score for sel in draws for s in sel]
    return {"episodes": [[s.episode_id for s in sel] for sel in draws], "S": [[s.score for s in sel] for sel in draws],
            "S_mean": sum(scores) / len(scores) if scores else float("nan"),
            "truth": {k: round(sum(c.get(k, 0) for c in per) / len(per), 2) for k in names}, "truth_replicates": per,
            "replicates": len(draws)}


def _artifacts(summary: dict[str, Any]) -> None:
    from prefect.artifacts import create_link_artifact, create_markdown_artifact

    t = summary["result"]["table"]
    rows = "\n".join(f"| {k} | {t[k]['pos_err_mm']['mean']:.1f} [{t[k]['pos_err_mm']['lo']:.1f}, {t[k]['pos_err_mm']['hi']:.1f}] | "
                     f"{t[k]['within_share']['mean']:.2f} | {t[k]['S']['mean']:.1f} | {summary['subsets'][k]['S_mean']:.1f} |"
                     for k in t)
    create_markdown_artifact(key="vista-score-controlled", description="VISTA score-controlled experiment",
                             markdown=f"**{summary['verdict']}**\n\n| subset | position error mm [95 %] | within 5 mm / 1 deg | "
                                      f"S of desired | S of training data |\n|---|---|---|---|---|\n{rows}\n")
    create_link_artifact(key="vista-score-controlled-report", link=Path(summary["report"]).as_uri(),
                         link_text="score-controlled report", description="the experiment's HTML report")
