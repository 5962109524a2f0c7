"""The verdict on one episode for one robot, as asked: placement (home, a fixed one, or searched)
and optional retiming -- the one scoring path of ``vista score``, the flows and the benchmarks.

``S``, ``s_sr``, ``s_ef`` and the raw measures describe the placement that was asked for;
``S_home`` is always the home placement's (the paper's rule), ``S_placed`` the best placement's
when searched (>= ``S_home``: home is a candidate), ``retime_factor`` / ``S_retimed`` the
retiming's (None when not asked or when even ``k_max`` does not reach the target).
"""

from __future__ import annotations

from dataclasses import dataclass

from vista_core.embodiment import Embodiment
from vista_core.episode import Episode
from vista_core.replay.alignment import Placement
from vista_core.replay.engine import EpisodeScore, ReplayParams, score_episode
from vista_core.replay.placement import PlacementParams, RetimeParams, polish, retime, screener_for, search_placement
from vista_core.scoring.aggregate import ScoreParams
from vista_core.scoring.continuity import ContinuityMeasures, continuity_measures
from vista_core.settings import Settings, setting


class VerdictParams(Settings):
    """What is asked of a verdict beyond the replay settings."""

    placement: str = setting("home", pattern="^(home|search|fixed)$",
                             description="home: the paper's rule; search: the best rigid placement; fixed: ``fixed_offset_m``/``fixed_yaw_deg``")
    search: PlacementParams = setting(default_factory=PlacementParams)
    fixed_offset_m: tuple[float, float, float] = setting((0.0, 0.0, 0.0), description="a stored dataset placement (m)")
    fixed_yaw_deg: float = setting(0.0, ge=-180, le=180)
    retime: RetimeParams | None = setting(None, description="find the slow-down that makes the demonstration executable")


@dataclass
class Verdict:
    score: EpisodeScore  # the asked-for placement's replay
    home: EpisodeScore  # the home placement's replay (the same object when asked for home)
    placement: Placement
    S_home: float
    S_placed: float | None
    retime_factor: float | None
    retimed: EpisodeScore | None
    n_screens: int = 0
    n_replays: int = 1  # full replays spent (the home replay, the placed candidates', the retiming's)

    @property
    def S_retimed(self) -> float | None:
        if self.retime_factor == 1.0:
            return self.score.S
        return self.retimed.S if self.retimed is not None else None


def verdict(ep: Episode, emb: Embodiment, replay: ReplayParams | None = None, score_params: ScoreParams | None = None,
            params: VerdictParams | None = None, *, continuity: ContinuityMeasures | None = None) -> Verdict:
    """Replay ``ep`` on ``emb`` as ``params`` asks (see module doc)."""
    rp = replay or ReplayParams()
    vp = params or VerdictParams()
    cont = continuity or continuity_measures(ep)
    home = score_episode(ep, emb, rp, score_params, continuity=cont)
    chosen, placement, S_placed, n_screens, n_replays = home, Placement(), None, 0, 1
    if vp.placement == "fixed":
        placement = Placement(tuple(vp.fixed_offset_m), vp.fixed_yaw_deg)
        chosen = home if placement.is_home else score_episode(ep, emb, rp, score_params, placement=placement, continuity=cont)
        S_placed = chosen.S
    elif vp.placement == "search":
        S_placed = home.S
        if home.S < vp.search.good_enough:
            screener = screener_for(ep, emb, rp.control_hz, vp.search.waypoints, score_params, rp.ik, rp.home)
            found = search_placement(screener, vp.search)
            n_screens = found.n_screens
            def replay_at(pl: Placement) -> EpisodeScore:
                return score_episode(ep, emb, rp, score_params, placement=pl, continuity=cont)

            for candidate in found.top(vp.search.replays, vp.search.spread_m):  # the screen ranks, full replays decide
                placed = replay_at(candidate)
                n_replays += 1
                if placed.S > chosen.S:  # home is a candidate: never report worse than home
                    chosen, placement, S_placed = placed, candidate, placed.S
            if not placement.is_home:
                best, replayed, n = polish(replay_at, placement, chosen.S, vp.search)
                n_replays += n
                if replayed is not None:
                    chosen, placement, S_placed = replayed, best, replayed.S
    factor, retimed = None, None
    if vp.retime is not None:
        def slowed(k: float) -> EpisodeScore:
            nonlocal n_replays
            n_replays += 1
            return score_episode(ep, emb, rp, score_params, placement=placement, time_scale=k, continuity=cont)

        factor, retimed = retime(slowed, vp.retime, s_ef_at_1=chosen.s_ef)
    return Verdict(chosen, home, placement, home.S, S_placed, factor, retimed, n_screens, n_replays)
