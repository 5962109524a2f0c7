"""``ingest_and_validate``: discover -> pre-check -> continuity -> replay scores -> catalog.

Incremental and idempotent: an episode's row is written only when it is new or changed, and a
(content hash, embodiment, replay hash) already scored is not replayed. Each scoring task writes
its batch's rows as one catalog part, atomically, when it finishes, so an interrupted run keeps its
finished batches and a re-run does only the rest. (The catalog folder must therefore be on storage
the Ray workers share.)
"""

from __future__ import annotations

import sys
import uuid
from typing import Any

from prefect import flow, get_run_logger
from prefect.runtime import flow_run
from pydantic import BaseModel, Field

from flows.runners import ray_runner
from tasks.validation import list_episodes, precheck_batch, score_batch, write_part, write_report
from vista_core import ingest
from vista_core.catalog.query import known_state
from vista_core.catalog.store import Catalog
from vista_core.formats import ReadOptions
from vista_core.precheck import PrecheckConfig
from vista_core.replay.engine import ReplayParams
from vista_core.replay.verdict import VerdictParams
from vista_core.scoring.aggregate import ScoreParams


class IngestParameters(BaseModel):
    """What a user sets in the Prefect UI (rendered as a form)."""

    source: str = Field(description="folder or file of raw episodes")
    catalog: str = Field("vista-out/catalog", description="catalog folder (created if missing)")
    embodiments: list[str] = Field(default_factory=lambda: ["rm75", "acone", "r1pro"])
    format: str | None = Field(None, description="force a reader (default: auto-detect)")
    fps: float | None = Field(None, gt=0, description="sample rate (Hz) for files that store no timestamps")
    state_layout: str | None = Field(None, description="LeRobot observation.state layout (default: from names, else width)")
    lock_wait_s: float = Field(3600.0, ge=0, description="how long to wait for another run writing the same catalog (s)")
    scoring: ScoreParams = Field(default_factory=ScoreParams, description="weights, g curves, collision thresholds")
    precheck: PrecheckConfig = Field(default_factory=PrecheckConfig)
    replay: ReplayParams = Field(default_factory=ReplayParams)
    verdict: VerdictParams = Field(default_factory=VerdictParams, description="placement (home / search / fixed) and retiming")
    batch_size: int = Field(25, ge=1, description="episodes per Ray task (each task costs ~0.35 s of orchestration here)")
    ray_address: str = Field("", description="Ray cluster address; empty = a local Ray")
    ray_num_cpus: int | None = Field(None, description="CPUs for a local Ray (default: all)")
    diagnostics: bool = Field(False, description="write per-tick Parquet diagnostics next to the catalog")


def _chunks(items: list, n: int) -> list[list]:
    return [items[i:i + n] for i in range(0, len(items), n)]


@flow(name="ingest-and-validate-run")
def _ingest(params: IngestParameters, run_id: str) -> dict[str, Any]:
    log = get_run_logger()
    catalog = Catalog(params.catalog)
    opts = ReadOptions(fps=params.fps, state_layout=params.state_layout)

    def waiting(holder: dict[str, Any]) -> None:
        msg = (f"catalog {catalog.root} is being written by {holder.get('owner')} (pid {holder.get('pid')} on "
               f"{holder.get('host')}); waiting up to {params.lock_wait_s:.0f} s")
        log.warning(msg)
        if sys.stderr.isatty():
            print(msg, file=sys.stderr)

    with catalog.lock(f"ingest run {run_id}", wait_s=params.lock_wait_s, on_wait=waiting):
        return _ingest_locked(params, run_id, catalog, opts, log)


def _ingest_locked(params: IngestParameters, run_id: str, catalog: Catalog, opts: ReadOptions, log) -> dict[str, Any]:
    refs = list_episodes(params.source, params.format, opts)
    known_eps, scored = known_state(catalog)
    batches = _chunks(refs, params.batch_size)
    pre = [precheck_batch.submit(b, params.precheck, run_id, params.scoring, opts) for b in batches]
    rows = [r for f in pre for r in f.result()]
    changed = [r for r in rows if known_eps.get(r["episode_id"]) != (r["content_hash"], r["precheck_passed"], tuple(r["reasons"]))]
    write_part(params.catalog, "episodes", changed, run_id)
    passed = {r["episode_id"]: r["content_hash"] for r in rows if r["precheck_passed"]}
    by_id = {ref.episode_id: ref for ref in refs}
    diag = str(catalog.root / "diagnostics") if params.diagnostics else None
    futures = []
    n_todo = 0
    for emb in params.embodiments:
        rh = ingest.replay_hash(emb, params.replay, params.verdict)
        todo = [by_id[e] for e, h in passed.items() if (h, emb, rh) not in scored]
        n_todo += len(todo)
        futures += [score_batch.submit(b, emb, params.replay, params.scoring, run_id, diag, params.catalog, opts, params.verdict)
                    for b in _chunks(todo, params.batch_size)]
    n_scored = 0
    if sys.stderr.isatty() and futures:  # a progress bar for people at a terminal
        from tqdm import tqdm

        futures = tqdm(futures, desc="replay batches", unit="batch", file=sys.stderr)
    for f in futures:  # each batch wrote its own catalog part when it finished
        n_scored += f.result()
    stats = {"run_id": run_id, "catalog": str(catalog.root), "listed": len(refs), "episode_rows_written": len(changed),
             "precheck_passed": len(passed), "precheck_failed": len(rows) - len(passed), "replays": n_scored,
             "skipped_already_scored": len(passed) * len(params.embodiments) - n_todo}
    stats["report"] = write_report(params.catalog, params.model_dump(mode="json"), run_id)
    log.info("ingest: %s", stats)
    return stats


@flow(name="ingest_and_validate")
def ingest_and_validate(params: IngestParameters) -> dict[str, Any]:
    """Validate raw episodes into the scored catalog (heavy work as Ray tasks)."""
    run_id = str(flow_run.get_id() or uuid.uuid4())
    runner = ray_runner(params.ray_address, params.ray_num_cpus)
    return _ingest.with_options(task_runner=runner)(params, run_id)
