"""Tasks of the validation flows: list, pre-check, score, write, re-score.

Prefect's input-hash caching is off (``NO_CACHE``): the catalog is the cache (what is already
scored is skipped by content and replay hashes), and hashing large inputs would cost seconds.
"""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path
from typing import Any

from prefect import task
from prefect.cache_policies import NO_CACHE

from vista_core import ingest
from vista_core.catalog.query import Known
from vista_core.catalog.store import Catalog
from vista_core.formats import ReadOptions
from vista_core.precheck import PrecheckConfig
from vista_core.replay.engine import ReplayParams
from vista_core.replay.verdict import VerdictParams
from vista_core.scoring.aggregate import ScoreParams


@task(name="list-episodes", cache_policy=NO_CACHE, retries=2, retry_delay_seconds=2)
def list_episodes(source: str, format: str | None = None, options: ReadOptions | None = None) -> list[ingest.EpisodeRef]:
    return ingest.list_refs(source, format, options)


def _transient(task, task_run, state) -> bool:
    """Retry a batch only for what a retry can mend (a worker lost, a network error), not for a
    catalog that refuses its rows: that answer would be the same three times over."""
    from vista_core.catalog.store import CatalogError

    try:
        exc = state.result(raise_on_failure=False)
    except Exception:  # noqa: BLE001 - a result that cannot be read: retry as before
        return True
    return not isinstance(exc, (CatalogError, ValueError, TypeError))


@task(name="validate-batch", cache_policy=NO_CACHE, retries=2, retry_delay_seconds=2, retry_condition_fn=_transient)
def validate_batch(refs: list[ingest.EpisodeRef], robot_folders: list[str], config: PrecheckConfig, replay: ReplayParams,
                   score_params: ScoreParams, run_id: str, known: dict[str, Known], options: ReadOptions | None,
                   verdict_params: VerdictParams | None, diagnostics_dir: str | None, catalog: str) -> dict[str, Any]:
    """Pre-check, continuity and every robot's replay for one batch, each episode read once; the
    batch's rows written as atomic catalog parts (so a finished batch survives whatever happens to
    the run after it). Returns counts (the pre-check failures by reason code too), ``work_cpu_s``
    (the CPU seconds of this thread on the work itself: reading, pre-check, replays; not Prefect's,
    Ray's or the catalog write's) and the Ray node that ran it."""
    work = time.thread_time()
    res = ingest.validate_batch(refs, robot_folders, config, replay, score_params, run_id, known=known, options=options,
                                verdict_params=verdict_params, diagnostics_dir=diagnostics_dir)
    work = time.thread_time() - work
    cat = Catalog(catalog)
    cat.append("episodes", res.episode_rows, run_id)
    cat.append("scores", res.score_rows, run_id)
    return {"listed": res.listed, "passed": res.passed, "episode_rows": len(res.episode_rows),
            "replays": len(res.score_rows), "skipped": res.skipped_replays, "failed_reasons": res.failed_reasons,
            "work_cpu_s": work, "node": _ray_node()}


def _ray_node() -> str:
    """The Ray node id this task runs on; ``local:<host>`` outside Ray (a Ray worker has ray
    imported already: it is not imported here for a run in the flow's own process)."""
    ray = sys.modules.get("ray")
    try:
        if ray is not None and ray.is_initialized():
            return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - not under Ray after all
        pass
    return f"local:{socket.gethostname()}"


@task(name="write-catalog-part", cache_policy=NO_CACHE, retries=2, retry_delay_seconds=1)
def write_part(catalog: str, table: str, rows, run_id: str) -> str | None:
    """``rows``: dicts or an Arrow table in the table's schema."""
    path = Catalog(catalog).append(table, rows, run_id)
    return str(path) if path else None


@task(name="rescore-table", cache_policy=NO_CACHE)
def rescore_table(table, params: ScoreParams, run_id: str):
    return ingest.rescore_table(table, params, run_id)


@task(name="select-episodes", cache_policy=NO_CACHE)
def select_episodes(catalog: str, policy):
    from vista_core.catalog.select import select

    return select(Catalog(catalog, create=False), policy)


@task(name="export-lerobot", cache_policy=NO_CACHE)
def export_lerobot(selected, out: str, fps: int, selection: dict[str, Any], retime: bool = False) -> dict[str, Any]:
    """Export the selected episodes (``retime``: each slowed by its retime factor); one that can no
    longer be read or written is skipped with its reason and the rest are exported. Returns
    ``{"dataset", "datasets", "written", "skipped"}``."""
    from vista_core.catalog.export import export_lerobot as _export, slowed

    factors = {s.episode_id: (s.retime_factor or 1.0) if retime else 1.0 for s in selected}
    from vista_core.progress import progress

    items = (it if not hasattr(it, "arms") else slowed(it, factors.get(it.episode_id, 1.0))
             for it in progress(_selected_episodes(selected), total=len(selected), desc="export", unit="ep"))
    try:
        res = _export(items, out, fps=fps, selection=selection)
    finally:  # staged copies of remote sources were kept while the export held their episodes
        from vista_core.formats import staging
        from vista_core.objectstore import is_remote

        for source in {s.source for s in selected if is_remote(s.source)}:
            staging.unstage(source)
    return {"dataset": str(res.dataset) if res.dataset else None, "datasets": {k: str(v) for k, v in res.datasets.items()},
            "written": {k: str(v) for k, v in res.written.items()}, "skipped": res.skipped}


def _selected_episodes(selected):
    """The selected episodes, each read with the reader settings it was ingested with; one whose
    content is no longer what the catalog scored (its source replaced or edited since the ingest)
    is a ``source_changed`` failure, so it is skipped with that reason, never exported under the
    old score."""
    from vista_core.episode import LoadFailure

    by_opts: dict[str | None, list] = {}
    want = {s.episode_id: s.content_hash for s in selected}
    for s in selected:
        by_opts.setdefault(s.read_options, []).append(ingest.EpisodeRef(s.source, s.format, s.episode_id))
    for opts, refs in by_opts.items():
        for _, item in ingest.load_refs(refs, ingest.options_from_json(opts), keep_staged=True):
            if not isinstance(item, LoadFailure) and (now := item.content_hash()) != want.get(item.episode_id, now):
                item = LoadFailure(item.episode_id, item.source, item.format, "source_changed",
                                   f"its content hash is {now[:12]}, the catalog scored {want[item.episode_id][:12]}: the source "
                                   "changed since the ingest (run vista ingest again to score it as it is now)")
            yield item


@task(name="write-report", cache_policy=NO_CACHE)
def write_report(catalog: str, run: dict[str, Any], run_id: str) -> str:
    """HTML report next to the catalog + Prefect artifacts on the calling run: the summary table
    (markdown) and a link to the report."""
    from prefect.artifacts import create_link_artifact, create_markdown_artifact

    from vista_core.report.html import report_data, summary_markdown, write_report as _write

    cat = Catalog(catalog)
    data = report_data(cat)  # one read of the catalog for both
    path = _write(cat, cat.root / "reports" / f"report-{run_id[:8]}.html", run=run, data=data)
    where = cat.put_file(path, f"reports/{path.name}")  # a remote catalog keeps its reports too
    link = where if "://" in where else Path(where).resolve().as_uri()
    create_markdown_artifact(markdown=summary_markdown(cat, link, data), key="vista-validation-summary",
                             description="VISTA validation summary")
    create_link_artifact(link=link, link_text=f"VISTA report {path.name}", key="vista-validation-report",
                         description="the self-contained HTML report (open in a browser)")
    return where
