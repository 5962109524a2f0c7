"""``build_umi_vqa``: episodes -> frames (Ray) -> annotation (concurrency-limited) -> shards.

Decode / de-duplicate / fisheye conversion run as one Ray task per batch of episodes. The
ground-truth annotator runs one task per frames part (it is local and free); an OpenAI-compatible
endpoint is driven by a single task whose client holds the concurrency limit, so the endpoint
never sees more than ``openai.concurrency`` requests at once. Every stage writes into the work
folder and is skipped when its output exists, so a re-run resumes and never pays twice (the
request ledger covers half-finished annotation).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from prefect import flow, get_run_logger
from pydantic import BaseModel, Field

from flows.params import arguments, takes
from flows.runners import task_runner
from tasks.validation import list_episodes
from tasks.vqa import annotate, finalize, prepare_frames, prepare_supplement
from vista_core.progress import progress
from vista_core.vqa.build import VQAConfig, frames_key, load_supplement


class VQAParameters(BaseModel):
    """Every setting of one UMI-VQA build: the flow's form, what the CLI builds, what the body reads."""

    source: str = Field(description="folder or file of raw episodes")
    out: str = Field("vista-out/umi-vqa", description="output folder: shards + manifest.json")
    vqa: VQAConfig = Field(default_factory=VQAConfig, description="frames, de-dup, fisheye, annotator and cleaning")
    supplement: str | None = Field(None, description="JSONL of perspective images with QA to convert to fisheye")
    format: str | None = Field(None, description="force a reader (default: auto-detect)")
    work: str | None = Field(None, description="work folder for resumable stages (default OUT/_work)")
    batch_size: int = Field(25, ge=1, description="episodes per Ray task")
    runner: Literal["auto", "ray", "local"] = Field("auto", description=(
        "auto: in this process for at most 8 episodes when no Ray address or CPU count is given (a Ray start "
        "costs ~15 s), else Ray"))
    ray_address: str = Field("", description="Ray cluster address; empty = a local Ray")
    ray_num_cpus: int | None = Field(None, ge=1, description="CPUs for a local Ray (default: all)")


def run_vqa(params: VQAParameters) -> dict[str, Any]:
    """Run :func:`build_umi_vqa` with ``params``."""
    return build_umi_vqa(**arguments(params))


def _chunks(items: list, n: int) -> list[list]:
    return [items[i:i + n] for i in range(0, len(items), n)]


@flow(name="build-umi-vqa-run")
def _build(params: VQAParameters) -> dict[str, Any]:
    log = get_run_logger()
    work = params.work or str(Path(params.out) / "_work")
    cfg = params.vqa
    refs = list_episodes(params.source, params.format)
    batches = _chunks(refs, params.batch_size)
    frame_futures = [prepare_frames.submit(b, cfg, work) for b in batches]
    sup_futures = []
    if params.supplement:
        items = load_supplement(params.supplement)
        sup_futures = [prepare_supplement.submit(b, cfg, work) for b in _chunks(items, 200)]
    summaries = [f.result() for f in progress(frame_futures, total=len(frame_futures), desc="vqa frames", unit="batch")]
    parts = [str(Path(work) / "frames" / f"{frames_key(b, cfg)}.parquet") for b in batches]
    if cfg.annotator == "groundtruth":
        futures = [annotate.submit([p], cfg, work) for p in parts]
        reply_lists = [f.result() for f in progress(futures, total=len(futures), desc="vqa annotate", unit="part")]
    else:
        reply_lists = [annotate.submit(parts, cfg, work).result()] if parts else []
    replies = [r for lst in reply_lists for r in lst]
    manifest = finalize.submit(work, params.out, cfg, summaries, [r["part"] for r in replies],
                               [f.result() for f in sup_futures]).result()
    failed = sum(r.get("failed", 0) for r in replies)
    if failed:
        log.warning("%d annotation requests failed; re-run the flow to retry them (paid replies are in the ledger)", failed)
    log.info("umi-vqa: %d images, %d QA in %d shards", manifest["n_images"], manifest["n_qa"], len(manifest["shards"]))
    return manifest


@flow(name="build_umi_vqa")
@takes(VQAParameters)
def build_umi_vqa(params: VQAParameters) -> dict[str, Any]:
    """Build UMI-VQA shards from raw episodes (decode/de-dup/fisheye as Ray tasks)."""
    _, prefect_runner = task_runner(params.runner, params.ray_address, params.ray_num_cpus, params.source, params.format)
    return _build.with_options(task_runner=prefect_runner)(params)
