"""Overall scores and re-scoring from raw measures (no replay).

``S(xi, e) = 100 * prod_i (s_i / 100) ** w_i`` with ``w_i >= 0`` and ``sum w_i = 3`` (default
1, 1, 1, then ``S = s_tc * s_sr * s_ef / 1e4``). ``S_cross(xi)`` is the mean of S over the
embodiments. Every score is a function of five raw measures -- the largest sample step (m, deg),
the minimum self-collision distance (m) and the largest tracking error (m, deg) -- so new weights,
curves or collision thresholds are applied by :func:`rescore` without replaying anything.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vista_core.scoring.continuity import continuity_score
from vista_core.scoring.curves import CollisionMap, GCurve, rotation_curve, translation_curve
from vista_core.settings import Settings, setting


class ScoreParams(Settings):
    """Everything that maps raw measures to scores."""

    weights: tuple[float, float, float] = setting(
        (1.0, 1.0, 1.0), description="w1 (continuity s_tc), w2 (self-collision s_sr), w3 (fidelity s_ef): each >= 0, sum 3")
    pos_curve: GCurve = setting(default_factory=translation_curve)
    rot_curve: GCurve = setting(default_factory=rotation_curve)
    collision: CollisionMap = setting(default_factory=CollisionMap)

    def check(self) -> None:
        w = self.weights
        if not all(np.isfinite(x) and x >= 0 for x in w) or not abs(sum(w) - 3.0) <= 1e-9:
            raise ValueError(f"weights must be >= 0 and sum to 3, got {w}")


@dataclass(frozen=True)
class RawMeasures:
    """What a replay measured; NaN where not measured (e.g. a pre-check failure)."""

    max_step_pos_m: float
    max_step_rot_deg: float
    min_collision_dist_m: float
    max_track_pos_err_m: float
    max_track_rot_err_deg: float


#: the raw measures' names, in the order of :class:`RawMeasures` (and of the catalog's columns)
RAW_MEASURES = ("max_step_pos_m", "max_step_rot_deg", "min_collision_dist_m", "max_track_pos_err_m", "max_track_rot_err_deg")
#: per replay kept for re-scoring S_home / S_placed / S_retimed: what depends on the replay
REPLAY_RAW = ("min_collision_dist_m", "max_track_pos_err_m", "max_track_rot_err_deg")


@dataclass(frozen=True)
class Scores:
    s_tc: float
    s_sr: float
    s_ef: float
    S: float


def overall(s_tc: float, s_sr: float, s_ef: float, weights=(1.0, 1.0, 1.0)) -> float:
    """S = 100 * prod (s_i/100)^w_i (a zero score with weight 0 counts as 1, as 0^0 = 1)."""
    s = np.array([s_tc, s_sr, s_ef], dtype=np.float64) / 100.0
    return float(100.0 * np.prod(np.power(s, np.asarray(weights, dtype=np.float64))))


def rescore(raw: RawMeasures, params: ScoreParams | None = None) -> Scores:
    """All scores from the raw measures under ``params``."""
    p = params or ScoreParams()
    s_tc = continuity_score(raw.max_step_pos_m, raw.max_step_rot_deg, p.pos_curve, p.rot_curve)
    s_sr = float(p.collision(raw.min_collision_dist_m))
    s_ef = float(min(p.pos_curve(1000.0 * raw.max_track_pos_err_m), p.rot_curve(raw.max_track_rot_err_deg)))
    return Scores(s_tc, s_sr, s_ef, overall(s_tc, s_sr, s_ef, p.weights))


def cross_embodiment(scores_by_embodiment: dict[str, float]) -> float:
    """S_cross: the mean of S over the embodiments (NaN for none)."""
    vals = list(scores_by_embodiment.values())
    return float(np.mean(vals)) if vals else float("nan")


def rescore_arrays(max_step_pos_m, max_step_rot_deg, min_collision_dist_m, max_track_pos_err_m, max_track_rot_err_deg,
                   params: ScoreParams | None = None) -> dict[str, np.ndarray]:
    """:func:`rescore` over arrays of raw measures at once (same formulas, vectorised)."""
    p = params or ScoreParams()
    f = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    s_tc = np.minimum(p.pos_curve(1000.0 * f(max_step_pos_m)), p.rot_curve(f(max_step_rot_deg)))
    s_sr = p.collision(f(min_collision_dist_m))
    s_ef = np.minimum(p.pos_curve(1000.0 * f(max_track_pos_err_m)), p.rot_curve(f(max_track_rot_err_deg)))
    w = np.asarray(p.weights, dtype=np.float64)
    S = 100.0 * np.power(s_tc / 100.0, w[0]) * np.power(s_sr / 100.0, w[1]) * np.power(s_ef / 100.0, w[2])
    return {"s_tc": s_tc, "s_sr": s_sr, "s_ef": s_ef, "S": S}
