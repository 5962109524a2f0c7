"""Catalog schema (version 3; parts of versions 1 and 2 read with the newer columns as NULL).

``episodes`` -- one row per episode (latest ingest wins):
    episode_id, source, format, content_hash, arms (list), n_samples, duration_s,
    precheck_passed, reasons (list), details (list), notes (list: what the reader trimmed or
    repaired), read_options (JSON: the reader settings it was read with, so export reads it the
    same way), s_tc, max_step_pos_m, max_step_rot_deg, sample_hz, run_id, ingested_at (UTC)
``scores`` -- one row per (content_hash, embodiment, replay_hash, score_version):
    episode_id, content_hash, embodiment, replay_hash (embodiment model + replay parameters +
    scorer version: what a replay depends on), score_version (hash of weights and curves: what
    re-scoring depends on), scorer_version, weights (list), raw measures (max_step_pos_m,
    max_step_rot_deg, min_collision_dist_m, max_track_pos_err_m, max_track_rot_err_deg),
    s_tc, s_sr, s_ef, S, min_collision_pair (list), best_clearance_m (where s_sr < 50: the largest
    clearance any posture keeps at the closest tick with the TCPs held and within the velocity
    budget from the tick before, m; version 3), cause, control_hz, n_ticks, diagnostics
    (path or null), error (why the replay could not run: then every score is null),
    placement_mode ("home" | "search" | "fixed"), S_home (the home placement's S), S_placed (the
    best placement's, searched; or the fixed one's), placement_offset_m ([x, y, z] robot frame) and
    placement_yaw_deg of the placement S describes, retime_factor and S_retimed (null when not
    asked or unreachable), home_raw / placed_raw / retimed_raw ([min_collision_dist_m,
    max_track_pos_err_m, max_track_rot_err_deg] of each replay, so re-scoring covers them too),
    run_id, scored_at (UTC). S, s_sr and s_ef describe the placement that was asked for.
``selections`` -- one row per selected episode of an export:
    selection_id, policy ("pretrain" | "finetune"), threshold, embodiment (finetune target or
    null), score_version, episode_id, content_hash, score (S_cross or S), dataset (path),
    run_id, selected_at (UTC)
S_cross is derived at query time (mean S over the embodiments scored under one score_version;
null when any of them has no S). No float column ever holds NaN or Infinity: null instead.
"""

from __future__ import annotations

import pyarrow as pa

from vista_core.scoring.aggregate import RAW_MEASURES, REPLAY_RAW

SCHEMA_VERSION = 3
#: catalogs this code reads (older parts lack the newer columns)
READABLE_VERSIONS = (1, 2, 3)

EPISODES = pa.schema([
    ("episode_id", pa.string()), ("source", pa.string()), ("format", pa.string()), ("content_hash", pa.string()),
    ("arms", pa.list_(pa.string())), ("n_samples", pa.int64()), ("duration_s", pa.float64()),
    ("precheck_passed", pa.bool_()), ("reasons", pa.list_(pa.string())), ("details", pa.list_(pa.string())),
    ("notes", pa.list_(pa.string())), ("read_options", pa.string()),
    ("s_tc", pa.float64()), ("max_step_pos_m", pa.float64()), ("max_step_rot_deg", pa.float64()),
    ("sample_hz", pa.float64()), ("run_id", pa.string()), ("ingested_at", pa.timestamp("us", tz="UTC")),
])

SCORES = pa.schema([
    ("episode_id", pa.string()), ("content_hash", pa.string()), ("embodiment", pa.string()),
    ("replay_hash", pa.string()), ("score_version", pa.string()), ("scorer_version", pa.string()),
    ("weights", pa.list_(pa.float64())),
    *[(k, pa.float64()) for k in RAW_MEASURES],
    ("s_tc", pa.float64()), ("s_sr", pa.float64()), ("s_ef", pa.float64()), ("S", pa.float64()),
    ("min_collision_pair", pa.list_(pa.string())), ("best_clearance_m", pa.float64()), ("cause", pa.string()),
    ("control_hz", pa.float64()), ("n_ticks", pa.int64()), ("diagnostics", pa.string()), ("error", pa.string()),
    ("placement_mode", pa.string()), ("S_home", pa.float64()), ("S_placed", pa.float64()),
    ("placement_offset_m", pa.list_(pa.float64())), ("placement_yaw_deg", pa.float64()),
    ("retime_factor", pa.float64()), ("S_retimed", pa.float64()),
    *[(f"{k}_raw", pa.list_(pa.float64())) for k in ("home", "placed", "retimed")],
    ("run_id", pa.string()), ("scored_at", pa.timestamp("us", tz="UTC")),
])
#: REPLAY_RAW (from vista_core.scoring.aggregate): per replay kept for re-scoring S_home / S_placed / S_retimed

SELECTIONS = pa.schema([
    ("selection_id", pa.string()), ("policy", pa.string()), ("threshold", pa.float64()), ("embodiment", pa.string()),
    ("score_version", pa.string()), ("episode_id", pa.string()), ("content_hash", pa.string()), ("score", pa.float64()),
    ("dataset", pa.string()), ("run_id", pa.string()), ("selected_at", pa.timestamp("us", tz="UTC")),
])

TABLES = {"episodes": EPISODES, "scores": SCORES, "selections": SELECTIONS}
#: natural keys: a later row with the same key replaces an earlier one when read
KEYS = {"episodes": ("episode_id",), "scores": ("content_hash", "embodiment", "replay_hash", "score_version"),
        "selections": ("selection_id", "episode_id")}
