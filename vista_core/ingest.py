"""Batch-level steps of ``ingest_and_validate`` and ``rescore`` (pure: no Prefect, no Ray).

Work is addressed by :class:`~vista_core.formats.refs.EpisodeRef` (container path + format +
episode id), small and serialisable, so batches can travel to remote workers. One batch step
(:func:`validate_batch`) reads each episode **once** -- pre-check, continuity (once), then the
replay on every requested robot -- and returns the batch's episode and score rows; the caller
writes them as catalog parts, so a driver only ever holds counts. What a replay depends on is
hashed into ``replay_hash`` (the robot's files, the replay parameters, placement and retiming, the
scorer version); what re-scoring depends on into ``score_version`` (weights and curves). A
(content_hash, embodiment, replay_hash) already in the catalog is never replayed again.

Robots are addressed by their folder (resolved by the caller, e.g. ``robots.resolve``): nothing
here searches for a robots package.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable

from vista_core.clock import utcnow
from vista_core.embodiment import Embodiment, load_embodiment
from vista_core.episode import Episode, LoadFailure
from vista_core.formats import ReadOptions
from vista_core.formats.refs import EpisodeRef, list_refs, load_refs
from vista_core.precheck import PrecheckConfig, precheck
from vista_core.replay.diagnostics import write_diagnostics
from vista_core.replay.engine import SCORER_VERSION, ReplayParams
from vista_core.replay.verdict import VerdictParams, verdict
from vista_core.scoring.aggregate import RAW_MEASURES, REPLAY_RAW, RawMeasures, ScoreParams, rescore
from vista_core.scoring.continuity import continuity_measures, continuity_score

if TYPE_CHECKING:  # the catalog's record of an episode (vista_core.catalog sits below the ingest)
    from vista_core.catalog.query import Known

__all__ = ["EpisodeRef", "list_refs", "load_refs", "validate_batch", "score_item", "score_row", "replay_hash", "verdict_key",
           "score_version", "rescore_table", "robot"]


def _hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


@lru_cache(maxsize=16)
def _robot(folder: str, stamp: tuple) -> Embodiment:
    return load_embodiment(folder)


def robot(folder: str | Path) -> Embodiment:
    """The robot in ``folder``, loaded once per process (reloaded when its files change)."""
    f = Path(folder).resolve()
    stamp = tuple((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in sorted(f.iterdir()) if p.is_file())
    return _robot(str(f), stamp)


def replay_hash(robot_folder: str | Path, replay: ReplayParams, verdict_params: VerdictParams | None = None) -> str:
    """Hash of what a replay result depends on: the robot's files, replay parameters, placement and
    retiming asked for, scorer."""
    folder = Path(robot_folder)
    files = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}
    key = {"files": files, "replay": replay.model_dump(exclude={"keep_diagnostics"}), "scorer": SCORER_VERSION}
    vp = verdict_params or VerdictParams()
    if vp != VerdictParams():  # the home placement without retiming keeps the key it always had
        key["verdict"] = verdict_key(vp)
    return _hash(key)


def verdict_key(vp: VerdictParams) -> dict[str, Any]:
    """What of the verdict settings a replay result depends on: the search's settings only when
    the placement is searched (a fixed placement's replay does not change with them)."""
    return vp.model_dump(exclude=None if vp.placement == "search" else {"search"})


def score_version(params: ScoreParams) -> str:
    return _hash(params.model_dump())


def options_json(options: ReadOptions | None) -> str:
    """The reader settings as JSON (stored with each episode row, so export reads it the same way)."""
    return json.dumps(asdict(options or ReadOptions()), sort_keys=True)


def options_from_json(text: str | None) -> ReadOptions:
    return ReadOptions(**json.loads(text)) if text else ReadOptions()


def episode_row(item: Episode | LoadFailure, pre, cont, sp: ScoreParams, opts: str, run_id: str) -> dict[str, Any]:
    """The episodes-table row of one pre-checked episode (s_tc and its raw maxima when it passed)."""
    row = {**{k: v for k, v in asdict(pre).items() if k in ("episode_id", "source", "format", "content_hash", "arms",
                                                             "n_samples", "duration_s", "reasons", "details", "notes")},
           "precheck_passed": pre.passed, "read_options": opts, "run_id": run_id, "ingested_at": utcnow(),
           "s_tc": None, "max_step_pos_m": None, "max_step_rot_deg": None, "sample_hz": None}
    if cont is not None:
        row.update(s_tc=continuity_score(cont.max_step_pos_m, cont.max_step_rot_deg, sp.pos_curve, sp.rot_curve),
                   max_step_pos_m=cont.max_step_pos_m, max_step_rot_deg=cont.max_step_rot_deg, sample_hz=cont.sample_hz)
    return row


@dataclass
class BatchResult:
    episode_rows: list[dict[str, Any]]
    score_rows: list[dict[str, Any]]
    listed: int = 0
    passed: int = 0
    skipped_replays: int = 0
    failed_reasons: dict[str, int] = field(default_factory=dict)  # pre-check reason code -> episodes failing with it


def validate_batch(refs: list[EpisodeRef], robot_folders: list[str], config: PrecheckConfig, replay: ReplayParams,
                   score_params: ScoreParams, run_id: str, *, known: dict[str, Known] | None = None,
                   options: ReadOptions | None = None, verdict_params: VerdictParams | None = None,
                   diagnostics_dir: str | None = None) -> BatchResult:
    """Read each episode of the batch once: pre-check, continuity (once), the replay on every robot
    not already scored for this content. Episode rows only for new or changed episodes."""
    known = known or {}
    embs = [robot(f) for f in robot_folders]
    hashes = {e.name: replay_hash(f, replay, verdict_params) for e, f in zip(embs, robot_folders)}
    opts = options_json(options)
    out = BatchResult([], [])
    for _, item in load_refs(refs, options):
        out.listed += 1
        pre = precheck(item, config)
        cont = continuity_measures(item) if pre.passed and isinstance(item, Episode) else None
        k = known.get(pre.episode_id)
        if k is None or (k.content_hash, k.precheck_passed, k.reasons) != (pre.content_hash, pre.passed, tuple(pre.reasons)):
            out.episode_rows.append(episode_row(item, pre, cont, score_params, opts, run_id))
        if cont is None:
            for code in pre.reasons:
                out.failed_reasons[code] = out.failed_reasons.get(code, 0) + 1
            continue
        out.passed += 1
        done = k.scored if k is not None and k.content_hash == pre.content_hash else frozenset()
        for emb in embs:
            if (emb.name, hashes[emb.name]) in done:
                out.skipped_replays += 1
                continue
            out.score_rows.append(score_row(item, emb, replay, score_params, replay_hash=hashes[emb.name], run_id=run_id,
                                            diagnostics_dir=diagnostics_dir, verdict_params=verdict_params, continuity=cont))
    return out


def _no_scores(replay: ReplayParams) -> dict[str, Any]:
    """The score columns of a row that has no replay (pre-check failed, or the replay failed)."""
    return {**{k: None for k in RAW_MEASURES}, "s_tc": None, "s_sr": None, "s_ef": None, "S": None,
            "min_collision_pair": None, "best_clearance_m": None, "cause": None, "control_hz": replay.control_hz, "n_ticks": None, "diagnostics": None,
            "S_home": None, "S_placed": None, "placement_offset_m": None, "placement_yaw_deg": None, "retime_factor": None,
            "S_retimed": None, "home_raw": None, "placed_raw": None, "retimed_raw": None}


def score_row(item: Episode, emb, replay: ReplayParams, score_params: ScoreParams, *, replay_hash: str,
              run_id: str, diagnostics_dir: str | None = None, verdict_params: VerdictParams | None = None,
              continuity=None) -> dict[str, Any]:
    """One score-table row for ``item`` on ``emb`` (the one scoring path: flows and ``vista score``).
    A replay that raises, or measures something non-finite, is contained: the row says why in
    ``error`` and every score is null."""
    vp = verdict_params or VerdictParams()
    if bool(diagnostics_dir) != replay.keep_diagnostics:
        replay = replay.model_copy(update={"keep_diagnostics": bool(diagnostics_dir)})
    base = {"episode_id": item.episode_id, "content_hash": item.content_hash(), "embodiment": emb.name,
            "replay_hash": replay_hash, "score_version": score_version(score_params), "scorer_version": SCORER_VERSION,
            "weights": list(score_params.weights), "run_id": run_id, "scored_at": utcnow(), "placement_mode": vp.placement}
    empty = _no_scores(replay)
    try:
        v = verdict(item, emb, replay, score_params, vp, continuity=continuity)
        res = v.score
        values = [getattr(res.raw, k) for k in RAW_MEASURES] + [res.s_tc, res.s_sr, res.s_ef, res.S]
        if not all(math.isfinite(float(x)) for x in values):
            raise FloatingPointError(f"the replay measured non-finite values ({', '.join(f'{x:g}' for x in values)})")
        diag = str(write_diagnostics(res, emb, Path(diagnostics_dir))) if diagnostics_dir else None
    except Exception as exc:  # noqa: BLE001 - one broken replay never stops the batch
        return {**base, **empty, "error": f"{type(exc).__name__}: {exc}"[:2000]}

    def raw_of(r):
        return None if r is None else [getattr(r.raw, k) for k in REPLAY_RAW]

    retimed = res if v.retime_factor == 1.0 else v.retimed
    return {**base, **{k: getattr(res.raw, k) for k in RAW_MEASURES},
            "s_tc": res.s_tc, "s_sr": res.s_sr, "s_ef": res.s_ef, "S": res.S, "min_collision_pair": res.min_collision_pair,
            "best_clearance_m": res.best_clearance_m, "cause": res.cause, "control_hz": res.control_hz, "n_ticks": res.n_ticks, "diagnostics": diag, "error": None,
            "S_home": v.S_home, "S_placed": v.S_placed, "placement_offset_m": list(v.placement.offset_m),
            "placement_yaw_deg": v.placement.yaw_deg, "retime_factor": v.retime_factor, "S_retimed": v.S_retimed,
            "home_raw": raw_of(v.home), "placed_raw": raw_of(res) if v.S_placed is not None else None,
            "retimed_raw": raw_of(retimed)}


def score_item(item: Episode | LoadFailure, embs: list, replay: ReplayParams, score_params: ScoreParams,
               verdict_params: VerdictParams | None = None, *, diagnostics_dir: str | None = None, run_id: str = "cli",
               config: PrecheckConfig | None = None) -> list[dict[str, Any]]:
    """Pre-check one episode, then score rows on every embodiment (continuity computed once), each
    with the pre-check outcome (``reasons``: codes; ``details``: what and where, one line each), the
    sample rate and S_cross (null unless every robot scored)."""
    from vista_core.scoring.aggregate import cross_embodiment

    pre = precheck(item, config)
    cont = continuity_measures(item) if pre.passed and isinstance(item, Episode) else None
    rows = []
    for emb in embs:
        if cont is None:
            row = {"episode_id": pre.episode_id, "embodiment": emb.name, **_no_scores(replay), "error": None,
                   "placement_mode": (verdict_params or VerdictParams()).placement}
        else:
            row = score_row(item, emb, replay, score_params, replay_hash=replay_hash(emb.root, replay, verdict_params),
                            run_id=run_id, diagnostics_dir=diagnostics_dir, verdict_params=verdict_params, continuity=cont)
        row.update(precheck_passed=pre.passed, reasons=pre.reasons, details=pre.details, sample_hz=cont.sample_hz if cont else None)
        rows.append(row)
    scored = {r["embodiment"]: r["S"] for r in rows if r.get("S") is not None}
    s_cross = cross_embodiment(scored) if len(scored) == len(embs) else None
    for r in rows:
        r["S_cross"] = s_cross
    return rows


def rescore_table(table, params: ScoreParams, run_id: str):
    """New score rows (a pyarrow Table in the scores schema) from existing rows' raw measures,
    vectorised: S and its three scores, and S_home / S_placed / S_retimed from their replays' raws."""
    import numpy as np
    import pyarrow as pa

    from vista_core.catalog.schema import SCORES
    from vista_core.scoring.aggregate import rescore_arrays

    cols = {k: table.column(k).to_numpy(zero_copy_only=False) for k in RAW_MEASURES}
    new = rescore_arrays(*(cols[k] for k in RAW_MEASURES), params)
    n = table.num_rows
    out = table.select([f for f in SCORES.names if f in table.column_names])
    for f in SCORES:
        if f.name not in out.column_names:
            out = out.append_column(f, pa.nulls(n, f.type))
    out = out.select(SCORES.names)

    def again(name: str) -> pa.Array:
        raws = out.column(f"{name}_raw").to_pylist()
        have = np.array([r is not None for r in raws], dtype=bool)
        vals = np.array([r if r is not None else [np.nan] * 3 for r in raws], dtype=np.float64).reshape(n, 3)
        S = rescore_arrays(cols["max_step_pos_m"], cols["max_step_rot_deg"], vals[:, 0], vals[:, 1], vals[:, 2], params)["S"]
        return pa.array(np.where(have, S, 0.0), pa.float64(), mask=~have)

    updates = {"score_version": pa.array([score_version(params)] * n, pa.string()),
               "weights": pa.array([list(params.weights)] * n, pa.list_(pa.float64())),
               "run_id": pa.array([run_id] * n, pa.string()),
               "scored_at": pa.array([utcnow()] * n, pa.timestamp("us", tz="UTC")),
               **{k: pa.array(v, pa.float64()) for k, v in new.items()},
               "S_home": again("home"), "S_placed": again("placed"), "S_retimed": again("retimed")}
    for name, arr in updates.items():
        out = out.set_column(out.schema.get_field_index(name), name, arr)
    return out.cast(SCORES)


def rescore_rows(rows: Iterable[dict[str, Any]], params: ScoreParams, run_id: str) -> list[dict[str, Any]]:
    """New score rows from the raw measures of existing ones (no replay); row-wise reference."""
    sv = score_version(params)
    out = []
    for r in rows:
        s = rescore(RawMeasures(*(r[k] for k in RAW_MEASURES)), params)
        out.append({**r, "score_version": sv, "weights": list(params.weights), "s_tc": s.s_tc, "s_sr": s.s_sr,
                    "s_ef": s.s_ef, "S": s.S, "run_id": run_id, "scored_at": utcnow()})
    return out


def score_refs(refs: list[EpisodeRef], robot_folders: list[str], replay: ReplayParams, score_params: ScoreParams,
               verdict_params: VerdictParams | None = None, options: ReadOptions | None = None,
               diagnostics_dir: str | None = None, config: PrecheckConfig | None = None) -> list[dict[str, Any]]:
    """:func:`score_item` rows for a batch of refs (each episode read once, every robot): the unit
    of work ``vista score --jobs`` hands to each worker process."""
    embs = [robot(f) for f in robot_folders]
    rows: list[dict[str, Any]] = []
    for _, item in load_refs(refs, options):
        rows += score_item(item, embs, replay, score_params, verdict_params, diagnostics_dir=diagnostics_dir, config=config)
    return rows


def ref_chunks(refs: list[EpisodeRef], jobs: int) -> list[list[EpisodeRef]]:
    """Refs in order, in chunks of about len/(4 jobs) (at least 1): enough chunks to balance the
    workers, each a few episodes (a container's episodes stay together where they fall)."""
    size = max(1, len(refs) // (4 * jobs))
    return [refs[i:i + size] for i in range(0, len(refs), size)]


def score_refs_parallel(refs: list[EpisodeRef], robot_folders: list[str], replay: ReplayParams, score_params: ScoreParams,
                        verdict_params: VerdictParams | None = None, options: ReadOptions | None = None,
                        diagnostics_dir: str | None = None, jobs: int = 1,
                        progress: Callable[[Iterable[Any], int, str], Iterable[Any]] | None = None) -> list[dict[str, Any]]:
    """:func:`score_refs` over ``refs`` on ``jobs`` worker processes (forked from this one, so the
    models and imports are loaded once), rows in the refs' order. ``progress(iterable, total,
    description)`` wraps the batches as they finish (a progress bar), if given."""
    from functools import partial

    jobs = max(1, min(jobs, len(refs)))
    chunks = ref_chunks(refs, jobs)
    work = partial(score_refs, robot_folders=robot_folders, replay=replay, score_params=score_params,
                   verdict_params=verdict_params, options=options, diagnostics_dir=diagnostics_dir)
    wrap = progress or (lambda it, total, desc: it)
    results: list[list[dict[str, Any]]] = [[] for _ in chunks]
    if jobs == 1:
        for i in wrap(range(len(chunks)), len(chunks), "score"):
            results[i] = work(chunks[i])
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("fork")) as pool:
            futures = {pool.submit(work, c): i for i, c in enumerate(chunks)}
            for f in wrap(as_completed(futures), len(futures), f"score ({jobs} jobs)"):
                results[futures[f]] = f.result()
    return [r for part in results for r in part]
