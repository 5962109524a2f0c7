"""``ingest_and_validate``: discover -> pre-check -> continuity -> replay scores -> catalog.

One task per batch of episodes reads each episode once: pre-check, continuity, the replay on every
robot. Incremental and idempotent: an episode's row is written only when it is new or changed, and
a (content hash, embodiment, replay hash) already scored is not replayed. Each task writes its
batch's rows as catalog parts, atomically, when it finishes, so an interrupted run keeps its
finished batches and a re-run does only the rest; the driver keeps counts only. Source and
catalog must be where every Ray worker reaches them: a shared folder, or ``s3://`` URIs
(:mod:`vista_core.objectstore`), so workers on other machines need no shared file system.
"""

from __future__ import annotations

import math
import sys
import uuid
from collections import Counter
from pathlib import Path
from typing import Any, Literal

from prefect import flow, get_run_logger
from prefect.context import FlowRunContext
from prefect.runtime import flow_run
from pydantic import BaseModel, Field

from flows.forms import (AdvancedSettings, ComputeSettings, ReaderSettings, Weights, robot_list, score_params,
                         verdict_params)
from flows.params import arguments, takes
from flows.runners import task_runner
from tasks.validation import list_episodes, validate_batch, write_report
from vista_core.catalog.query import known_state
from vista_core.catalog.store import Catalog
from vista_core.formats import ReadOptions
from vista_core.progress import progress
from vista_core.replay.verdict import VerdictParams
from vista_core.scoring.aggregate import ScoreParams


DEFAULT_ROBOTS = ["rm75", "acone", "r1pro"]


class IngestParameters(BaseModel):
    """Every setting of one ingest run, grouped as the flow's form shows them (a few key settings on
    top; reader, compute and expert settings folded): the form, what the CLI and code build, and
    what the flow's body reads."""

    source: str = Field(description="folder or file of raw episodes, or an s3:// URI")
    catalog: str = Field("vista-out/catalog", description="catalog folder or s3:// URI (created if missing)")
    embodiments: robot_list(DEFAULT_ROBOTS) = Field(default_factory=lambda: list(DEFAULT_ROBOTS))  # type: ignore[valid-type]
    weights: Weights = Field(default_factory=Weights, description="S = 100 (s_tc/100)^w1 (s_sr/100)^w2 (s_ef/100)^w3")
    placement: Literal["home", "search", "fixed"] = Field("home", description=(
        "where the demonstration sits relative to each robot: home (the paper's rule), search (the best rigid "
        "placement), fixed (advanced: fixed offset and yaw)"))
    retime: bool = Field(False, description="also find the slow-down that makes each demonstration executable")
    keep_diagnostics: bool = Field(False, description=(
        "write per-tick Parquet diagnostics beside the catalog (for `vista view`, `plot-replay` and the report's plots)"))
    reader: ReaderSettings = Field(default_factory=ReaderSettings)
    compute: ComputeSettings = Field(default_factory=ComputeSettings)
    advanced: AdvancedSettings = Field(default_factory=AdvancedSettings)

    @property
    def scoring(self) -> ScoreParams:
        """What maps the raw measures to scores (weights and the advanced curves)."""
        return score_params(self.weights, self.advanced.scoring)

    @property
    def verdict(self) -> VerdictParams:
        """Placement and retiming as the replay takes them."""
        return verdict_params(self.placement, self.retime, self.advanced)

    @property
    def read_options(self) -> ReadOptions:
        """The reader settings (``reader.fps`` Hz, ``reader.state_layout``) as the readers take them."""
        return ReadOptions(fps=self.reader.fps, state_layout=self.reader.state_layout)


MAX_AUTO_BATCH = 200
MIN_AUTO_BATCH = 20


def batch_plan(n_episodes: int, asked: int | None, cpus: int) -> list[int]:
    """Episodes of each task, in submission order (they sum to ``n_episodes``).

    ``asked``: that many each (but at least ~8 tasks when there are few episodes, so every worker
    has work). Automatically: guided self-scheduling. Each next task takes ``ceil(R / cpus)`` of
    the ``R`` episodes still unassigned, between ``MIN_AUTO_BATCH`` and ``hi = ceil(n / (4 cpus))``
    (at most ``MAX_AUTO_BATCH``), a remainder below the smallest joining the last task: large tasks
    first (each task costs ~0.3 CPU-s of orchestration, so fewer are cheaper), then ever smaller
    ones, so the workers finish together instead of one waiting out the other's last 200-episode
    task (2,000 episodes on 2 CPUs: 13 tasks, 200 x 9, 100, 50, 25, 25, instead of 10 x 200)."""
    if n_episodes <= 0:
        return []
    cpus = max(1, cpus)
    if asked is not None:
        size = max(1, min(asked, math.ceil(n_episodes / 8)))
        return [min(size, n_episodes - i) for i in range(0, n_episodes, size)]
    hi = max(1, min(MAX_AUTO_BATCH, math.ceil(n_episodes / (4 * cpus))))
    lo = min(MIN_AUTO_BATCH, hi)
    plan, left = [], n_episodes
    while left > 0:
        size = min(left, max(lo, min(hi, math.ceil(left / cpus))))
        if left - size < lo:  # no last task smaller than the smallest
            size = left if left <= hi else size
        plan.append(size)
        left -= size
    return plan


def _worker_cpus() -> int:
    """CPUs of the Ray cluster the run's task runner is connected to (1 when unknown or not on Ray)."""
    ray = sys.modules.get("ray")  # not imported for a run in this process
    try:
        return int(ray.cluster_resources().get("CPU", 1)) if ray is not None and ray.is_initialized() else 1
    except Exception:
        return 1


def _split(items: list, sizes: list[int]) -> list[list]:
    out, i = [], 0
    for n in sizes:
        out.append(items[i:i + n])
        i += n
    return out


def _ingest(params: IngestParameters, run_id: str, runner: Any) -> dict[str, Any]:
    """The run's work, its batches submitted to ``runner`` (started, and this flow run's context
    switched to it, for as long as the run lasts)."""
    with runner, FlowRunContext.get().model_copy(update={"task_runner": runner}):
        return _ingest_on_runner(params, run_id)


def _ingest_on_runner(params: IngestParameters, run_id: str) -> dict[str, Any]:
    log = get_run_logger()
    catalog = Catalog(params.catalog)
    catalog.check_writable(("episodes", "scores", "reports"))  # before any work: a read-only catalog is one line
    opts = params.read_options

    def waiting(holder: dict[str, Any]) -> None:
        msg = (f"catalog {catalog.uri} is being written by {holder.get('owner')} (pid {holder.get('pid')} on "
               f"{holder.get('host')}); waiting up to {params.compute.lock_wait_s:.0f} s")
        log.warning(msg)
        if sys.stderr.isatty():
            print(msg, file=sys.stderr)

    with catalog.lock(f"ingest run {run_id}", wait_s=params.compute.lock_wait_s, on_wait=waiting):
        return _ingest_locked(params, run_id, catalog, opts, log)


def _ingest_locked(params: IngestParameters, run_id: str, catalog: Catalog, opts: ReadOptions, log) -> dict[str, Any]:
    import robots

    refs = list_episodes(params.source, params.reader.format, opts)
    known = known_state(catalog)
    folders = [str(Path(robots.resolve(e)).resolve()) for e in params.embodiments]  # absolute: workers run elsewhere
    if params.keep_diagnostics and catalog.remote:
        raise ValueError("diagnostics are written as local files beside the catalog: use a local catalog folder "
                         "for --diagnostics (an s3:// catalog keeps scores only)")
    diag = str(catalog.root / "diagnostics") if params.keep_diagnostics else None
    futures = [validate_batch.submit(b, folders, params.advanced.precheck, params.advanced.replay, params.scoring, run_id,
                                     {r.episode_id: known[r.episode_id] for r in b if r.episode_id in known},
                                     opts, params.verdict, diag, params.catalog)
               for b in _split(refs, batch_plan(len(refs), params.compute.batch_size, _worker_cpus()))]
    futures = progress(futures, total=len(futures), desc="ingest", unit="batch")  # at a terminal
    totals: dict[str, int] = {"listed": 0, "passed": 0, "episode_rows": 0, "replays": 0, "skipped": 0}
    nodes: set[str] = set()
    work_cpu_s = 0.0
    reasons: Counter[str] = Counter()  # a few codes at most: the driver's memory does not grow with the corpus
    failed: list[str] = []
    for f in futures:  # each batch wrote its own catalog parts when it finished; the driver keeps counts
        try:
            c = f.result()
        except Exception as exc:  # noqa: BLE001 - one batch's failure never costs the others theirs
            failed.append(f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:300])
            log.error("ingest: a batch failed (the other batches are kept): %s", failed[-1])
            continue
        for k in totals:
            totals[k] += c[k]
        reasons.update(c.get("failed_reasons", {}))
        work_cpu_s += c.get("work_cpu_s", 0.0)
        if c.get("node"):
            nodes.add(c["node"])
    stats = {"run_id": run_id, "catalog": catalog.uri, "listed": totals["listed"],
             "episode_rows_written": totals["episode_rows"], "precheck_passed": totals["passed"],
             "precheck_failed": totals["listed"] - totals["passed"],
             "precheck_failed_by_reason": dict(sorted(reasons.items(), key=lambda kv: (-kv[1], kv[0]))), "replays": totals["replays"],
             "skipped_already_scored": totals["skipped"], "tasks": len(futures), "nodes_used": len(nodes),
             "work_cpu_s": round(work_cpu_s, 3), "failed_batches": len(failed), "batch_errors": failed[:5]}
    return stats


@flow(name="ingest_and_validate")
@takes(IngestParameters)
def ingest_and_validate(params: IngestParameters) -> dict[str, Any]:
    """Validate raw episodes into the scored catalog: pre-check, replay on every robot, scores (heavy
    work as Ray tasks). Incremental: a re-run scores only what is new or changed."""
    run_id = str(flow_run.get_id() or uuid.uuid4())
    c = params.compute
    kind, runner = task_runner(c.runner, c.ray_address, c.ray_num_cpus, params.source, params.reader.format,
                               params.read_options)
    stats = {**_ingest(params, run_id, runner), "runner": kind}
    stats["report"] = write_report(params.catalog, params.model_dump(mode="json"), run_id)
    get_run_logger().info("ingest: %s", stats)
    return stats


def run_ingest(params: IngestParameters) -> dict[str, Any]:
    """Run :func:`ingest_and_validate` with the settings of ``params``."""
    return ingest_and_validate(**arguments(params))
