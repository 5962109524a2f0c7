"""Batch-level steps of ``ingest_and_validate`` and ``rescore`` (pure: no Prefect, no Ray).

Work is addressed by :class:`EpisodeRef` (container path + format + episode id), small and
serialisable, so batches can travel to remote workers; each step re-opens its containers once per
batch. What a replay depends on is hashed into ``replay_hash`` (the embodiment's files, the replay
parameters, the scorer version); what re-scoring depends on into ``score_version`` (weights and
curves). A (content_hash, embodiment, replay_hash) already in the catalog is never replayed again.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterable

from vista_core.catalog.schema import RAW_MEASURES, REPLAY_RAW
from vista_core.catalog.store import utcnow
from vista_core.embodiment import load_robot
from vista_core.episode import Episode, LoadFailure
from vista_core.formats import FORMATS, ReadOptions, discover, episode_id_for
from vista_core.formats.base import guarded
from vista_core.precheck import PrecheckConfig, precheck
from vista_core.replay.diagnostics import write_diagnostics
from vista_core.replay.engine import SCORER_VERSION, ReplayParams
from vista_core.replay.verdict import VerdictParams, verdict
from vista_core.scoring.aggregate import RawMeasures, ScoreParams, rescore
from vista_core.scoring.continuity import continuity_measures, continuity_score


@dataclass(frozen=True)
class EpisodeRef:
    container: str
    format: str
    episode_id: str


def _hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def list_refs(source: str | Path, format: str | None = None, options: ReadOptions | None = None) -> list[EpisodeRef]:
    """Every episode under ``source`` (unreadable containers included: their failure is a ref too)."""
    source = Path(source)
    base = source if source.is_dir() else source.parent
    refs = []
    for path, fmt in discover(source, format):
        eid = episode_id_for(path, base)
        for item in guarded(fmt, path, eid, FORMATS[fmt].read(path, eid, options or ReadOptions())):
            refs.append(EpisodeRef(str(path), fmt, item.episode_id))
    return refs


def load_refs(refs: Iterable[EpisodeRef], options: ReadOptions | None = None):
    """Yield (ref, Episode | LoadFailure), opening each container once."""
    by_container: dict[tuple[str, str], list[EpisodeRef]] = defaultdict(list)
    for r in refs:
        by_container[(r.container, r.format)].append(r)
    for (container, fmt), group in by_container.items():
        wanted = {r.episode_id: r for r in group}
        path = Path(container)
        first = group[0].episode_id.split("#")[0]
        for item in guarded(fmt, path, first, FORMATS[fmt].read(path, first, options or ReadOptions())):
            ref = wanted.pop(item.episode_id, None)
            if ref is not None:
                yield ref, item
        for ref in wanted.values():  # vanished since it was listed
            yield ref, LoadFailure(ref.episode_id, container, fmt, "unreadable_file", "episode no longer in its container")


def replay_hash(embodiment: str, replay: ReplayParams, verdict_params: VerdictParams | None = None) -> str:
    """Hash of what a replay result depends on: the robot's files, replay parameters, placement and
    retiming asked for, scorer."""
    from vista_core.embodiment import resolve_robot

    folder = resolve_robot(embodiment)
    files = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}
    key = {"files": files, "replay": replay.model_dump(exclude={"keep_diagnostics"}), "scorer": SCORER_VERSION}
    vp = verdict_params or VerdictParams()
    if vp != VerdictParams():  # the home placement without retiming keeps the key it always had
        key["verdict"] = vp.model_dump()
    return _hash(key)


def score_version(params: ScoreParams) -> str:
    return _hash(params.model_dump())


def options_json(options: ReadOptions | None) -> str:
    """The reader settings as JSON (stored with each episode row, so export reads it the same way)."""
    return json.dumps(asdict(options or ReadOptions()), sort_keys=True)


def options_from_json(text: str | None) -> ReadOptions:
    return ReadOptions(**json.loads(text)) if text else ReadOptions()


def precheck_batch(refs: list[EpisodeRef], config: PrecheckConfig, run_id: str,
                   score_params: ScoreParams | None = None, options: ReadOptions | None = None) -> list[dict[str, Any]]:
    """Episode-table rows: pre-check result plus s_tc and its raw maxima for passing episodes."""
    sp = score_params or ScoreParams()
    opts = options_json(options)
    rows = []
    for ref, item in load_refs(refs, options):
        r = precheck(item, config)
        row = {**{k: v for k, v in asdict(r).items() if k in ("episode_id", "source", "format", "content_hash", "arms",
                                                               "n_samples", "duration_s", "reasons", "details", "notes")},
               "precheck_passed": r.passed, "read_options": opts, "run_id": run_id, "ingested_at": utcnow(),
               "s_tc": None, "max_step_pos_m": None, "max_step_rot_deg": None, "sample_hz": None}
        if r.passed and isinstance(item, Episode):
            c = continuity_measures(item)
            row.update(s_tc=continuity_score(c.max_step_pos_m, c.max_step_rot_deg, sp.pos_curve, sp.rot_curve),
                       max_step_pos_m=c.max_step_pos_m, max_step_rot_deg=c.max_step_rot_deg, sample_hz=c.sample_hz)
        rows.append(row)
    return rows


def _no_scores(replay: ReplayParams) -> dict[str, Any]:
    """The score columns of a row that has no replay (pre-check failed, or the replay failed)."""
    return {**{k: None for k in RAW_MEASURES}, "s_tc": None, "s_sr": None, "s_ef": None, "S": None,
            "min_collision_pair": None, "cause": None, "control_hz": replay.control_hz, "n_ticks": None, "diagnostics": None,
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
            "cause": res.cause, "control_hz": res.control_hz, "n_ticks": res.n_ticks, "diagnostics": diag, "error": None,
            "S_home": v.S_home, "S_placed": v.S_placed, "placement_offset_m": list(v.placement.offset_m),
            "placement_yaw_deg": v.placement.yaw_deg, "retime_factor": v.retime_factor, "S_retimed": v.S_retimed,
            "home_raw": raw_of(v.home), "placed_raw": raw_of(res) if v.S_placed is not None else None,
            "retimed_raw": raw_of(retimed)}


def score_item(item: Episode | LoadFailure, embs: list, replay: ReplayParams, score_params: ScoreParams,
               verdict_params: VerdictParams | None = None, *, diagnostics_dir: str | None = None, run_id: str = "cli",
               config: PrecheckConfig | None = None) -> list[dict[str, Any]]:
    """Pre-check one episode, then score rows on every embodiment (continuity computed once), each
    with the pre-check outcome, the sample rate and S_cross (null unless every robot scored)."""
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
        row.update(precheck_passed=pre.passed, reasons=pre.reasons, sample_hz=cont.sample_hz if cont else None)
        rows.append(row)
    scored = {r["embodiment"]: r["S"] for r in rows if r.get("S") is not None}
    s_cross = cross_embodiment(scored) if len(scored) == len(embs) else None
    for r in rows:
        r["S_cross"] = s_cross
    return rows


def score_batch(refs: list[EpisodeRef], embodiment: str, replay: ReplayParams, score_params: ScoreParams, run_id: str,
                diagnostics_dir: str | None = None, options: ReadOptions | None = None,
                verdict_params: VerdictParams | None = None) -> list[dict[str, Any]]:
    """Score-table rows for ``refs`` (pre-check-passed episodes) on one embodiment."""
    emb = load_robot(embodiment)
    rh = replay_hash(embodiment, replay, verdict_params)
    return [score_row(item, emb, replay, score_params, replay_hash=rh, run_id=run_id, diagnostics_dir=diagnostics_dir,
                      verdict_params=verdict_params)
            for _, item in load_refs(refs, options) if isinstance(item, Episode)]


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
