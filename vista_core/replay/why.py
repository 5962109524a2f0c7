"""Why an episode scores what it does on one robot, in a few lines a user can act on.

:func:`explain` replays the episode at home with per-tick diagnostics and reads every number from
that replay (or from a replay it asks for):

- **what limited it**: the lowest of the three scores -- tracking (s_ef: reach, speed, a
  singularity, collision avoidance, a joint limit or controller lag, as the replay's diagnosed
  cause says), posture (s_sr: the closest self-collision pair) or the recording itself (s_tc: its
  largest step between samples, which no robot changes);
- **where**: the time and control tick, the arm, the joints or the link pair;
- **by how much**: the tracking error there (mm, deg), the pair's distance (mm), the step (mm, deg);
- **what would fix it**: the placement the search finds (:func:`~vista_core.replay.verdict.verdict`,
  full replays decide) when it raises S by more than ``gain`` points, the smallest slow-down that
  makes s_ef reach 90 when the cause is speed, or none.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vista_core.embodiment import Embodiment
from vista_core.episode import Episode
from vista_core.replay.engine import EpisodeScore, ReplayParams, score_episode
from vista_core.replay.placement import RetimeParams
from vista_core.replay.verdict import VerdictParams, verdict
from vista_core.scoring.aggregate import ScoreParams
from vista_core.scoring.continuity import continuity_measures


@dataclass
class Explanation:
    """The verdict explained: ``limit`` is "tracking", "posture", "recording" or "none"."""

    episode_id: str
    embodiment: str
    scores: dict[str, float]
    limit: str
    lines: list[str] = field(default_factory=list)
    fix: dict[str, Any] = field(default_factory=dict)

    def text(self) -> str:
        return "\n".join(self.lines)


def _tick(r: EpisodeScore, t_s: float) -> int:
    return int(np.argmin(np.abs(r.diagnostics["t_s"] - t_s)))


def explain(ep: Episode, emb: Embodiment, replay: ReplayParams | None = None, score_params: ScoreParams | None = None,
            *, gain: float = 2.0, fixes: bool = True) -> Explanation:
    """Explain ``ep`` on ``emb`` at home (see module doc); ``fixes=False`` skips the search and the
    retiming (one replay only)."""
    rp = (replay or ReplayParams()).model_copy(update={"keep_diagnostics": True})
    cont = continuity_measures(ep)
    r = score_episode(ep, emb, rp, score_params, continuity=cont)
    scores = {"S": r.S, "s_tc": r.s_tc, "s_sr": r.s_sr, "s_ef": r.s_ef}
    head = (f"{ep.episode_id} on {emb.name} at home: S {r.S:.1f} (s_tc {r.s_tc:.1f}, s_sr {r.s_sr:.1f}, s_ef {r.s_ef:.1f}; "
            f"{r.n_ticks} ticks at {r.control_hz:g} Hz)")
    lowest = min(("s_ef", r.s_ef), ("s_sr", r.s_sr), ("s_tc", r.s_tc), key=lambda kv: kv[1])
    out = Explanation(ep.episode_id, emb.name, scores, "none", [head])
    if lowest[1] >= 95.0:
        out.lines.append("nothing limits it: every score >= 95 at home")
        return out
    arm = r.max_track_arm
    k = _tick(r, r.max_track_t_s)
    pos_mm = 1000 * float(r.diagnostics[f"{arm}_pos_err_m"][k]) if arm else 0.0
    rot_deg = float(r.diagnostics[f"{arm}_rot_err_deg"][k]) if arm else 0.0
    kc = _tick(r, r.min_collision_t_s)
    pair = "–".join(r.min_collision_pair) if r.min_collision_pair else "no pair"
    tracking = (f"tracking: {arm} arm at t={r.max_track_t_s:.2f}s (tick {k}) is {pos_mm:.0f} mm / {rot_deg:.0f} deg from its "
                f"target (s_ef {r.s_ef:.1f}); the replay's cause: {r.cause}")
    posture = (f"posture: {pair} {1000 * r.raw.min_collision_dist_m:.0f} mm apart at t={r.min_collision_t_s:.2f}s "
               f"(tick {kc}; s_sr {r.s_sr:.1f})")
    recording = (f"recording: its largest step between samples is {1000 * cont.max_step_pos_m:.0f} mm / "
                 f"{cont.max_step_rot_deg:.0f} deg (s_tc {r.s_tc:.1f}; no robot or placement changes it)")
    by_score = {"s_ef": ("tracking", tracking), "s_sr": ("posture", posture), "s_tc": ("recording", recording)}
    out.limit = by_score[lowest[0]][0]
    out.lines.append("limited by " + by_score[lowest[0]][1])
    for name, (_, line) in by_score.items():
        if name != lowest[0] and scores[name] < 95.0:
            out.lines.append("also " + line)
    if not fixes:
        return out
    if out.limit == "recording":
        out.lines.append("fix: none on the robot's side (re-record, or drop the jump from the demonstration)")
        return out
    placed = verdict(ep, emb, rp.model_copy(update={"keep_diagnostics": False}), score_params,
                     VerdictParams(placement="search"), continuity=cont)
    speed = "velocity-limited" in r.cause
    retimed = None
    if speed or out.limit == "tracking":
        retimed = verdict(ep, emb, rp.model_copy(update={"keep_diagnostics": False}), score_params,
                          VerdictParams(retime=RetimeParams()), continuity=cont)
    fixes_found = []
    if placed.S_placed is not None and placed.S_placed > r.S + gain:
        off = placed.placement.offset_m
        out.fix["placement"] = {"offset_m": list(off), "yaw_deg": placed.placement.yaw_deg, "S": placed.S_placed,
                                "replays": placed.n_replays}
        fixes_found.append(f"placed at ({off[0]:+.2f}, {off[1]:+.2f}, {off[2]:+.2f}) m, {placed.placement.yaw_deg:+.0f} deg "
                           f"from home it scores S {placed.S_placed:.1f} (s_sr {placed.score.s_sr:.1f}, s_ef "
                           f"{placed.score.s_ef:.1f}; {placed.n_replays} replays)")
    if retimed is not None and retimed.retime_factor is not None and retimed.S_retimed is not None \
            and retimed.retime_factor > 1.0 and retimed.S_retimed > r.S + gain:
        out.fix["slow_down"] = {"factor": retimed.retime_factor, "S": retimed.S_retimed}
        fixes_found.append(f"played {retimed.retime_factor:.2f}x slower it scores S {retimed.S_retimed:.1f} "
                           f"(s_ef {retimed.retimed.s_ef:.1f})")
    if fixes_found:
        out.lines += [f"fix: {f}" for f in fixes_found]
    else:
        tried = "a placement within ±0.25 m / ±60 deg" + (" or a slow-down up to 3x" if retimed is not None else "")
        out.lines.append(f"fix: none found -- {tried} raises S by at most {gain:g} points")
    return out
