"""Verdicts about the demonstration, not about where we put it (issue acceptance, known answers).

- motions built in each robot's own joint space (within limits, <= 40 % of the velocity limits,
  >= 3 cm self-clearance) and written as TCP paths by forward kinematics score s_ef >= 95 and
  s_sr >= 50 on their robot; played 4x faster they fail the pre-check or score s_ef < 90;
- a slow straight line of 0.15 m from home along each axis, both arms at once, scores s_ef >= 95;
- a trajectory far beyond reach is "out of reach", the benchmark's +-8 cm one scores s_ef >= 95;
- a demonstration moving out of the home's reach gets S_placed >= S_home + 30 from the placement
  search (and S_placed >= S_home always);
- one that is only too fast gets a retime factor in (1, 3.05] and S_retimed within 5 of its S.
"""

from __future__ import annotations

import numpy as np
import pytest

import robots
from vista_core.episode import ArmTrack, Episode, uniform_timestamps_ns
from vista_core.precheck import PrecheckConfig, precheck
from vista_core.replay.engine import score_episode
from vista_core.replay.placement import RetimeParams
from vista_core.replay.verdict import VerdictParams, verdict
from vista_core.synth.feasible import faster, joint_space_motion

ROBOTS = ("rm75", "acone", "r1pro")
NO_CAMERA = PrecheckConfig(require_camera=False)  # these constructed episodes carry no video


@pytest.fixture(scope="module")
def embodiments():
    return {n: robots.load(n) for n in ROBOTS}


def line(direction, dist_m: float, speed_m_s: float, arms=("left", "right"), fps: float = 60.0) -> Episode:
    """Both arms move ``dist_m`` along ``direction`` at ``speed_m_s`` (smooth start and stop)."""
    seconds = dist_m / speed_m_s * 1.5  # the smoothstep's mean speed is 2/3 of its peak
    n = int(seconds * fps) + 1
    s = np.linspace(0, 1, n)
    s = s * s * (3 - 2 * s)
    out = {}
    for arm in arms:
        pos = np.array([0.4, 0.2 if arm == "left" else -0.2, 0.3]) + np.outer(s * dist_m, direction)
        out[arm] = ArmTrack(t_ns=uniform_timestamps_ns(n, fps), position=pos, quat_xyzw=np.tile([0, 0, 0, 1.0], (n, 1)),
                            gripper_width=np.full(n, 0.05))
    return Episode("line", "mem", "synthetic", out)


@pytest.mark.parametrize("name", ROBOTS)
def test_motions_from_the_robots_own_joint_space_score_high_and_fail_fast(embodiments, name):
    emb = embodiments[name]
    for seed in (0, 1):
        ep, _ = joint_space_motion(emb, seed, speed_frac=0.4, min_clearance_m=0.03)
        assert precheck(ep, NO_CAMERA).passed
        r = score_episode(ep, emb)
        assert r.s_ef >= 95.0 and r.s_sr >= 50.0, (seed, r.s_ef, r.s_sr, r.raw, r.cause)
        fast = faster(ep, 4.0)
        pre = precheck(fast, NO_CAMERA)
        rf = score_episode(fast, emb)
        assert not pre.passed or rf.s_ef < 90.0, (seed, pre.reasons, rf.s_ef, rf.cause)


@pytest.mark.parametrize("name", ROBOTS)
def test_slow_lines_of_15_cm_from_home_are_executed(embodiments, name):
    emb = embodiments[name]
    for axis in range(3):
        for sign in (1.0, -1.0):
            d = np.zeros(3)
            d[axis] = sign
            r = score_episode(line(d, 0.15, 0.05), emb)
            assert r.s_ef >= 95.0, (d, r.s_ef, r.raw, r.cause)


@pytest.mark.parametrize("name", ROBOTS)
def test_far_beyond_reach_is_out_of_reach_and_the_benchmark_trajectory_is_tracked(embodiments, name):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from replay_throughput import trajectory

    emb = embodiments[name]
    rng = np.random.default_rng(3)
    n = int(2.76 * 60) + 1
    t = np.linspace(0, 1, n)
    # a handheld-like path of a few cm, then five times larger: far beyond any arm's reach
    small = np.stack([np.sin(2 * np.pi * (t * f + p)) for f, p in zip(rng.uniform(0.5, 1.5, 3), rng.uniform(0, 1, 3))], 1) * 0.1
    big = Episode("x5", "mem", "synthetic", {"right": ArmTrack(t_ns=uniform_timestamps_ns(n, 60.0), position=5 * small,
                                                               quat_xyzw=np.tile([0, 0, 0, 1.0], (n, 1)), gripper_width=np.full(n, 0.05))})
    r = score_episode(big, emb)
    assert "out of reach" in r.cause, r.cause
    bench = score_episode(trajectory(12.0), emb)
    assert bench.s_ef >= 95.0, (bench.s_ef, bench.cause)


@pytest.mark.parametrize("name", ROBOTS)
def test_placement_search_finds_where_the_demonstration_fits(embodiments, name):
    from vista_core.replay.room import sweep

    emb = embodiments[name]
    reach, why = sweep(emb, "left", "+x", step_m=0.01, max_m=1.2)
    assert why != "max"
    ep = line(np.array([1.0, 0.0, 0.0]), reach + 0.12, 0.1)  # 12 cm further out than the home has room for
    v = verdict(ep, emb, params=VerdictParams(placement="search"))
    assert v.S_placed >= v.S_home + 30.0, (v.S_home, v.S_placed, v.placement, v.home.cause, v.score.cause)
    assert v.placement.offset_m[0] < -0.05  # moved back, towards the robot
    assert v.score.S == v.S_placed and v.home.S == v.S_home
    ok = line(np.array([0.0, 0.0, 1.0]), 0.1, 0.05)  # already fine at home
    w = verdict(ok, emb, params=VerdictParams(placement="search"))
    assert w.S_placed >= w.S_home and w.S_placed == w.score.S


@pytest.mark.parametrize("name", ROBOTS)
def test_retiming_repairs_a_demonstration_that_is_only_too_fast(embodiments, name):
    emb = embodiments[name]
    for seed in range(3, 30):
        ep, _ = joint_space_motion(emb, seed, speed_frac=0.4, amplitude_rad=0.7)
        orig = score_episode(ep, emb)
        fast = faster(ep, 3.0)
        v = verdict(fast, emb, params=VerdictParams(retime=RetimeParams()))
        if orig.s_ef >= 95.0 and v.score.s_ef < 90.0:
            break
    else:
        pytest.fail(f"no seed gives a demonstration that is only too fast on {name}")
    assert v.retime_factor is not None and 1.0 < v.retime_factor <= 3.05, v.retime_factor
    assert abs(v.S_retimed - orig.S) <= 5.0, (v.S_retimed, orig.S, v.retime_factor)


def test_dataset_placement_passes_more_episodes_than_home(embodiments):
    from vista_core.replay.engine import ReplayParams
    from vista_core.replay.placement import dataset_placement
    from vista_core.replay.room import sweep

    emb = embodiments["acone"]
    reach, _ = sweep(emb, "left", "+x", step_m=0.01, max_m=1.2)
    eps = [line(np.array([1.0, 0.0, 0.0]), reach + extra, 0.1) for extra in (0.06, 0.12)]
    res = dataset_placement(eps, emb, 80.0, ReplayParams())
    assert res.pass_home == 0 and res.pass_placed == 2, res.to_dict()
    assert res.placement.offset_m[0] < 0
    d = res.to_dict()
    assert d["pass_rate_home"] == 0.0 and d["pass_rate_placed"] == 1.0 and len(d["episodes"]) == 2


def test_rescoring_covers_home_placed_and_retimed_scores():
    import pyarrow as pa

    from vista_core import ingest
    from vista_core.catalog.schema import SCORES
    from vista_core.scoring.aggregate import RawMeasures, ScoreParams, rescore

    raw_home, raw_placed = [0.02, 0.03, 2.0], [0.05, 0.004, 0.5]
    row = {f.name: None for f in SCORES}
    row.update(episode_id="e", content_hash="h", embodiment="rm75", replay_hash="r", score_version="v", scorer_version="s",
               weights=[1.0, 1.0, 1.0], max_step_pos_m=0.004, max_step_rot_deg=0.5, min_collision_dist_m=raw_placed[0],
               max_track_pos_err_m=raw_placed[1], max_track_rot_err_deg=raw_placed[2], home_raw=raw_home, placed_raw=raw_placed,
               retimed_raw=None, run_id="r", scored_at=None)
    table = pa.Table.from_pylist([row], schema=SCORES)
    params = ScoreParams(weights=(0.5, 2.0, 0.5))
    out = ingest.rescore_table(table, params, "r2").to_pylist()[0]
    want_home = rescore(RawMeasures(0.004, 0.5, *raw_home), params).S
    want_placed = rescore(RawMeasures(0.004, 0.5, *raw_placed), params).S
    assert out["S_home"] == pytest.approx(want_home, abs=1e-12) and out["S_placed"] == pytest.approx(want_placed, abs=1e-12)
    assert out["S"] == pytest.approx(want_placed, abs=1e-12) and out["S_retimed"] is None


def test_export_writes_a_retimed_episode_slowed_by_its_factor(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from vista_core.catalog.export import export_lerobot, slowed
    from vista_core.synth.generate import SynthConfig, synth_episode

    ep = synth_episode(3, SynthConfig(image_size=16, n_waypoints=1, fps=30.0))
    slow = slowed(ep, 2.0)
    assert slow.duration_s == pytest.approx(2 * ep.duration_s, rel=1e-6)
    np.testing.assert_array_equal(slow.arms["left"].position, ep.arms["left"].position)  # same samples, slower clock
    a = export_lerobot([ep], tmp_path / "a", fps=30, selection={})
    b = export_lerobot([slow], tmp_path / "b", fps=30, selection={})
    na = LeRobotDataset("vista/export", root=a.dataset).num_frames
    nb = LeRobotDataset("vista/export", root=b.dataset).num_frames
    assert abs(nb - (2 * (na - 1) + 1)) <= 1, (na, nb)


def test_placement_search_matches_a_full_replay_grid_where_the_screen_alone_missed(embodiments):
    """rm75, both arms rising 0.5 m: the earlier search (10 undamped screens, one final replay)
    stayed at home (S 3.4) while the 45-replay grid of benchmarks/placement_search.py finds S 28.6
    at (+0.1, -0.1, -0.2) m. The search now replays its best screened candidates in full and
    polishes by full replays: it reaches at least that grid point's S - 2, with every replay
    counted and the answer the best of them."""
    from vista_core.replay.alignment import Placement

    emb = embodiments["rm75"]
    ep = line(np.array([0.0, 0.0, 1.0]), 0.5, 0.1)
    grid_best = score_episode(ep, emb, placement=Placement((0.1, -0.1, -0.2))).S
    v = verdict(ep, emb, params=VerdictParams(placement="search"))
    assert v.S_placed >= grid_best - 2.0, (v.S_home, v.S_placed, grid_best, v.placement)
    assert v.S_placed == v.score.S > v.S_home and not v.placement.is_home
    assert v.n_replays >= 1 + VerdictParams().search.replays  # home + the best screened candidates, at least
