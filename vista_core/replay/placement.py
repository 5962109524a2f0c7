"""Placement search and retiming: verdicts about the demonstration, not about where we put it.

**Placement.** A human demonstration starts wherever the person started; the paper's rule puts
its first pose at the robot's home TCP. The search looks for a rigid placement of the whole
demonstration (:class:`~vista_core.replay.alignment.Placement`: a translation of its start within
``±box_m`` of home and a yaw within ``±yaw_deg`` about the robot's vertical axis; both arms move
together) under which the robot executes it best:

1. **screen** each candidate kinematically on ``waypoints`` subsampled ticks: settle at the placed
   first pose (IK to convergence from home), then IK without physics from waypoint to waypoint.
   The candidate's estimate is ``min(g(IK residual))`` over the waypoints (the fidelity curves),
   times the self-collision map of the closest pair met, lowered when the joint speeds needed
   between waypoints exceed the velocity limits (``S_kin``);
2. **seed** on a lattice: every translation with ``lattice`` values per axis across the box (3:
   -box, 0, +box; 27 screens, home among them), so a placement that needs a move along several
   axes at once is found even where no single-axis move from home helps;
3. **refine** by a pattern search from the best seed: try ``±step`` (a quarter of the box, a
   quarter of the yaw range) along x, y, z and yaw, move to the best, halve the step, ``rounds``
   times (8 screens a round);
4. **replay** the best ``replays`` screened candidates at least ``spread_m`` apart in full, with
   physics -- a screen is an estimate, the full replay is the answer -- then
5. **polish by full replays**: from the best replayed candidate, try ``±polish_m`` along x, y and z
   with full replays, move to the best, halve, ``polish_rounds`` times (6 replays a round).

Home is always a candidate: when no placed replay beats the home replay, the result is the home
placement. ``benchmarks/placement_search.py`` compares the result with a 45-replay grid.

The screen's IK is damped (``SCREEN_DAMPING``): an undamped Gauss-Newton step towards a target out
of reach leaps to the joint limits, and its residual then ranks candidates by where the leap
landed, not by how close the arm can get.

**Retiming.** A demonstration that is only too fast becomes usable when played slower: the
smallest uniform slow-down ``k`` in ``[1, k_max]`` at which s_ef reaches ``target_s_ef`` *and* S is
within ``keep_s`` points of S at ``k_max`` (the best slowing can give: below the velocity limits a
joint controller still lags a little more the faster it goes, and a repair should keep most of the
demonstration's quality, not sit at the edge) is found by bisection over replays (``tol`` in k);
None when even ``k_max`` does not reach the target.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from vista_core.embodiment import Embodiment
from vista_core.episode import Episode
from vista_core.replay.alignment import AlignedTrajectory, Placement, align
from vista_core.replay.collisions import CollisionMonitor
from vista_core.scoring.aggregate import ScoreParams
from vista_core.settings import Settings, setting


#: the screen's IK damping (module doc: undamped steps towards unreachable targets leap)
SCREEN_DAMPING = 1e-2


class PlacementParams(Settings):
    """Where the search may put the demonstration and how hard it looks."""

    box_m: float = setting(0.25, ge=0, le=1.0, description="translation of the start within ±box_m of home (m, per axis)")
    yaw_deg: float = setting(60.0, ge=0, le=180, description="yaw about the robot's vertical axis within ±yaw_deg (deg)")
    waypoints: int = setting(20, ge=2, le=200, description="subsampled ticks each candidate is screened on")
    lattice: int = setting(3, ge=1, le=9, description="seed screens per axis across the box (odd: home among them)")
    rounds: int = setting(3, ge=1, le=8, description="pattern-search rounds (each halves the step)")
    replays: int = setting(6, ge=1, le=20, description="full replays of the best screened candidates")
    spread_m: float = setting(0.04, ge=0, le=1.0, description="...at least this far apart (m)")
    polish_m: float = setting(0.05, ge=0, le=0.5, description="first step of the full-replay polish (m; 0 = none)")
    polish_rounds: int = setting(2, ge=0, le=6, description="full-replay polish rounds (each halves the step)")
    good_enough: float = setting(99.0, ge=0, le=100, description="skip the search when home already scores this S")


class RetimeParams(Settings):
    k_max: float = setting(3.0, ge=1.0, le=20.0, description="largest slow-down factor tried")
    target_s_ef: float = setting(90.0, ge=0, le=100, description="s_ef the retimed replay must reach")
    keep_s: float = setting(5.0, ge=0, le=100, description="...and its S may be at most this far below S at k_max")
    tol: float = setting(0.02, gt=0, le=1.0, description="bisection stops when the bracket is this narrow (in k)")


@dataclass
class Screen:
    placement: Placement
    s_kin: float
    residual_m: float
    residual_deg: float
    min_dist_m: float
    speed_util: float


def _rank(s: Screen) -> tuple[float, float]:
    """Screens ordered best first by (S_kin, then the smaller residual)."""
    return (s.s_kin, -s.residual_m)


@dataclass
class SearchResult:
    best: Placement
    screens: list[Screen] = field(default_factory=list)

    @property
    def n_screens(self) -> int:
        return len(self.screens)

    def top(self, k: int, spread_m: float = 0.0) -> list[Placement]:
        """The ``k`` best screened placements other than home, best first, each at least
        ``spread_m`` (translation) or 10 deg (yaw) from every one before it."""
        out: list[Placement] = []
        for s in sorted((s for s in self.screens if not s.placement.is_home), key=_rank, reverse=True):
            p = s.placement
            if all(np.linalg.norm(np.subtract(p.offset_m, o.offset_m)) >= spread_m or abs(p.yaw_deg - o.yaw_deg) >= 10.0
                   for o in out):
                out.append(p)
            if len(out) == k:
                break
        return out


def polish(replay: Callable[[Placement], "object"], start: Placement, start_S: float, params: PlacementParams):
    """Pattern search by full replays from ``start`` (its S ``start_S``): try ``±step`` along x, y
    and z within the box, move to the best, halve the step, ``polish_rounds`` times. Returns
    (placement, its replay or None when ``start`` stays best, replays spent)."""
    best, best_S, best_r, n = start, start_S, None, 0
    step = params.polish_m
    for _ in range(params.polish_rounds if step > 0 else 0):
        round_best = None
        for axis in range(3):
            for sign in (1.0, -1.0):
                off = np.array(best.offset_m)
                off[axis] = np.clip(off[axis] + sign * step, -params.box_m, params.box_m)
                cand = Placement(tuple(float(v) for v in off), best.yaw_deg)
                if cand == best:
                    continue
                r = replay(cand)
                n += 1
                if round_best is None or r.S > round_best[1].S:
                    round_best = (cand, r)
        if round_best is not None and round_best[1].S > best_S:
            best, best_r, best_S = round_best[0], round_best[1], round_best[1].S
        step /= 2
    return best, best_r, n


class Screener:
    """Kinematic screening of placements for one aligned (home-placed) trajectory."""

    def __init__(self, traj: AlignedTrajectory, emb: Embodiment, n_waypoints: int, score: ScoreParams | None = None,
                 ik_params=None):
        from vista_core.replay.ik import IKParams, TickIK

        self.traj, self.emb = traj, emb
        self.sp = score or ScoreParams()
        self.arms = list(traj.arms)
        T = len(traj.t_s)
        self.idx = np.unique(np.linspace(0, T - 1, min(n_waypoints, T)).round().astype(int))
        # screening IK: no collision constraint or clearance term (the closest pair met is measured
        # instead), few iterations -- a cheap estimate; the final replay has everything on
        base = ik_params or IKParams()
        screen_ik = base.model_copy(update={"collision_avoidance": False, "clearance_m": 0.0, "tol_pos_m": 5e-4, "tol_rot_rad": 5e-3,
                                            "damping": max(base.damping, SCREEN_DAMPING)})
        self.ik = TickIK(emb, self.arms, 1.0 / traj.control_hz, screen_ik, velocity_limited=False)
        self.vmax = emb.velocity_limit.copy()
        self.dofs = self.ik.dofs
        self.monitor = CollisionMonitor(emb, 0.06)

    def __call__(self, placement: Placement) -> Screen:
        import mujoco

        arms = placement.apply({a: self._slice(a) for a in self.arms})
        q = self.ik.solve({a: (arms[a].position[0], arms[a].quat_wxyz[0]) for a in self.arms}, self.emb.home_qpos, max_iters=30).q
        worst_pos = worst_rot = 0.0
        min_dist, util = 1.0, 0.0
        d = mujoco.MjData(self.emb.model)
        t = self.traj.t_s[self.idx]
        for i in range(1, len(self.idx)):
            res = self.ik.solve({a: (arms[a].position[i], arms[a].quat_wxyz[i]) for a in self.arms}, q, max_iters=5)
            worst_pos = max(worst_pos, *res.pos_err_m.values())
            worst_rot = max(worst_rot, *(np.degrees(v) for v in res.rot_err_rad.values()))
            dt = max(t[i] - t[i - 1], 1e-6)
            util = max(util, float(np.max(np.abs(res.q - q)[self.dofs] / (self.vmax[self.dofs] * dt))))
            d.qpos[:] = res.q
            mujoco.mj_kinematics(self.emb.model, d)
            dist, _ = self.monitor(self.emb.model, d)
            min_dist = min(min_dist, dist)
            q = res.q
        s_ef = float(min(self.sp.pos_curve(1000 * worst_pos), self.sp.rot_curve(worst_rot)))
        s_sr = float(self.sp.collision(min_dist))
        # joint speeds over the limits cost fidelity: 10 points per 10 % over, roughly what lag costs
        speed = 100.0 if util <= 1.0 else max(0.0, 100.0 - 100.0 * (util - 1.0))
        return Screen(placement, s_ef * s_sr * speed / 1e4, worst_pos, worst_rot, min_dist, util)

    def _slice(self, arm: str):
        from vista_core.replay.alignment import ArmTargets

        a = self.traj.arms[arm]
        return ArmTargets(position=a.position[self.idx], quat_wxyz=a.quat_wxyz[self.idx],
                          gripper_m=None if a.gripper_m is None else a.gripper_m[self.idx])


def search_placement(screen: Callable[[Placement], Screen], params: PlacementParams) -> SearchResult:
    """Pattern search over (x, y, z, yaw) from home within the box (see module doc)."""
    out = SearchResult(Placement())
    seen: dict[tuple, Screen] = {}

    def evaluate(x: np.ndarray) -> Screen:
        key = tuple(np.round(x, 4))
        if key not in seen:
            s = screen(Placement(tuple(float(v) for v in x[:3]), float(x[3])))
            seen[key] = s
            out.screens.append(s)
        return seen[key]

    lim = np.array([params.box_m] * 3 + [params.yaw_deg])
    best = evaluate(np.zeros(4))
    if params.box_m > 0 and params.lattice > 1:
        axis = np.linspace(-params.box_m, params.box_m, params.lattice)
        for dx, dy, dz in np.array(np.meshgrid(axis, axis, axis, indexing="ij")).reshape(3, -1).T:
            s = evaluate(np.array([dx, dy, dz, 0.0]))
            if _rank(s) > _rank(best):
                best = s
    centre = np.array([*best.placement.offset_m, best.placement.yaw_deg])
    step = lim / 4
    for _ in range(params.rounds):
        cands = []
        for axis in range(4):
            if lim[axis] == 0:
                continue
            for sign in (1.0, -1.0):
                x = centre.copy()
                x[axis] = np.clip(x[axis] + sign * step[axis], -lim[axis], lim[axis])
                cands.append(evaluate(x))
        top = max(cands, key=_rank, default=best)
        if _rank(top) > _rank(best):
            best = top
            centre = np.array([*best.placement.offset_m, best.placement.yaw_deg])
        step = step / 2
    out.best = best.placement
    return out


def screener_for(ep: Episode, emb: Embodiment, control_hz: float, n_waypoints: int, score: ScoreParams | None = None,
                 ik_params=None, home: str = "default") -> Screener:
    emb = emb.with_home(home)
    return Screener(align(ep, emb, control_hz), emb, n_waypoints, score, ik_params)


def retime(replay_at: Callable[[float], "object"], params: RetimeParams, s_ef_at_1: float | None = None):
    """The smallest k in [1, k_max] whose replay reaches the target (see module doc) by bisection,
    and that replay; ``(1.0, None)`` when the demonstration needs none, ``(None, None)`` when even
    k_max does not reach it. ``replay_at(k)`` returns an
    :class:`~vista_core.replay.engine.EpisodeScore`."""
    if s_ef_at_1 is not None and s_ef_at_1 >= params.target_s_ef:
        return 1.0, None
    top = replay_at(params.k_max)
    if top.s_ef < params.target_s_ef:
        return None, None

    def good(r) -> bool:
        return r.s_ef >= params.target_s_ef and r.S >= top.S - params.keep_s

    lo, hi, best = 1.0, params.k_max, top
    while hi - lo > params.tol:
        mid = 0.5 * (lo + hi)
        r = replay_at(mid)
        if good(r):
            hi, best = mid, r
        else:
            lo = mid
    return hi, best


@dataclass
class DatasetPlacement:
    """One placement for a whole set of episodes (a fixed robot-and-table layout)."""

    placement: Placement
    threshold: float
    n_episodes: int
    pass_home: int
    pass_placed: int
    per_episode: list[dict] = field(default_factory=list)  # episode_id, S_home, S_placed

    def to_dict(self) -> dict:
        return {"offset_m": list(self.placement.offset_m), "yaw_deg": self.placement.yaw_deg, "threshold": self.threshold,
                "n_episodes": self.n_episodes, "pass_home": self.pass_home, "pass_placed": self.pass_placed,
                "pass_rate_home": self.pass_home / self.n_episodes if self.n_episodes else None,
                "pass_rate_placed": self.pass_placed / self.n_episodes if self.n_episodes else None,
                "episodes": self.per_episode}


def dataset_placement(episodes: list[Episode], emb: Embodiment, threshold: float, replay, score: ScoreParams | None = None,
                      params: PlacementParams | None = None, replay_fn: Callable | None = None,
                      progress: Callable[[str], None] | None = None) -> DatasetPlacement:
    """The placement maximising the number of ``episodes`` with S >= ``threshold``.

    The pattern search of :func:`search_placement` runs on the aggregate (how many episodes'
    screens pass, then their mean ``S_kin``); every episode is then replayed at home and at the
    chosen placement (``replay_fn(ep, placement)`` -> EpisodeScore), which decides the reported pass
    rates -- home is kept when the placement does not pass more episodes.
    """
    from vista_core.replay.engine import score_episode

    pp = params or PlacementParams()
    screeners = [screener_for(ep, emb, replay.control_hz, pp.waypoints, score, replay.ik, replay.home) for ep in episodes]

    def aggregate(pl: Placement) -> Screen:
        s = [sc(pl) for sc in screeners]
        n_pass = sum(x.s_kin >= threshold for x in s)
        mean = float(np.mean([x.s_kin for x in s])) if s else 0.0
        return Screen(pl, n_pass * 1000.0 + mean, float(np.mean([x.residual_m for x in s])) if s else 0.0, 0.0, 0.0, 0.0)

    found = search_placement(aggregate, pp)
    run = replay_fn or (lambda ep, pl: score_episode(ep, emb, replay, score, placement=pl))
    rows, home_ok, placed_ok = [], 0, 0
    for ep in episodes:
        h = run(ep, Placement())
        p = h if found.best.is_home else run(ep, found.best)
        rows.append({"episode_id": ep.episode_id, "S_home": h.S, "S_placed": p.S})
        home_ok += h.S >= threshold
        placed_ok += p.S >= threshold
        if progress:
            progress(ep.episode_id)
    best = found.best
    if placed_ok < home_ok:  # home is a candidate
        best, placed_ok = Placement(), home_ok
        for r in rows:
            r["S_placed"] = r["S_home"]
    return DatasetPlacement(best, threshold, len(episodes), home_ok, placed_ok, rows)
