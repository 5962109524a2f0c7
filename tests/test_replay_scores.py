"""Replay scoring on constructed trajectories with known qualitative answers (issue acceptance)."""

from __future__ import annotations

import numpy as np
import pytest

import robots
from vista_core.episode import ArmTrack, Episode, uniform_timestamps_ns
from vista_core.replay.engine import ReplayParams, score_episode
from vista_core.replay.ik import IKParams
from vista_core.rotations import quat_multiply, rotvec_to_quat
from vista_core.scoring.aggregate import ScoreParams, rescore
from vista_core.scoring.curves import CollisionMap, GCurve

FPS = 60.0
DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # xyzw, the synthetic "pointing down"


def make_episode(offsets_by_arm: dict[str, np.ndarray], fps: float = FPS, rot_z_rad: np.ndarray | None = None,
                 name: str = "constructed") -> Episode:
    """Arms start at a nominal pose and follow the given position offsets (N, 3) m."""
    arms = {}
    for arm, off in offsets_by_arm.items():
        n = off.shape[0]
        start = np.array([0.45, 0.2 if arm == "left" else -0.2, 0.25])
        quat = np.tile(DOWN, (n, 1))
        if rot_z_rad is not None:
            quat = quat_multiply(rotvec_to_quat(np.stack([np.zeros(n), np.zeros(n), rot_z_rad], 1)), quat)
        arms[arm] = ArmTrack(t_ns=uniform_timestamps_ns(n, fps), position=start + off, quat_xyzw=quat,
                             gripper_width=np.full(n, 0.05))
    return Episode(name, "mem", "synthetic", arms)


def circle(radius: float, seconds: float, fps: float = FPS, turns: float = 1.0) -> np.ndarray:
    t = np.linspace(0, 1, int(seconds * fps) + 1)
    s = t * t * (3 - 2 * t)  # smooth start and stop
    a = 2 * np.pi * turns * s
    return np.stack([radius * (np.cos(a) - 1), radius * np.sin(a), 0.5 * radius * np.sin(a)], axis=1)


@pytest.fixture(scope="module")
def embodiments():
    return {n: robots.load(n) for n in ("rm75", "acone", "r1pro")}


@pytest.fixture(scope="module")
def slow_results(embodiments):
    off = circle(0.03, 4.0)
    ep = make_episode({"left": off, "right": off * [1, -1, 1]})
    return ep, {n: score_episode(ep, e) for n, e in embodiments.items()}


@pytest.mark.parametrize("name", ["rm75", "acone", "r1pro"])
def test_slow_reachable_trajectory_scores_high(slow_results, name):
    _, res = slow_results
    r = res[name]
    assert r.s_ef >= 95.0, (r.s_ef, r.raw, r.cause)
    # rm75's elbow keeps ~43 mm between shoulder and forearm on this circle (s_sr 96): nothing closer
    assert r.s_sr >= 90.0, (r.raw.min_collision_dist_m, r.min_collision_pair)
    assert r.n_ticks == 201 and r.control_hz == 50.0 and r.sample_hz == pytest.approx(60.0)


@pytest.mark.parametrize("name", ["rm75", "acone", "r1pro"])
def test_trajectory_leaving_the_workspace_loses_fidelity(embodiments, name):
    off = circle(0.03, 4.0) * 20.0  # 0.6 m radius: far outside every arm's reach around home
    ep = make_episode({"left": off, "right": off * [1, -1, 1]})
    r = score_episode(ep, embodiments[name])
    assert r.s_ef < 30.0, (r.s_ef, r.raw)
    assert any(k in r.cause for k in ("position limit", "singularity", "out of reach", "velocity-limited",
                                      "collision avoidance")), r.cause


def crossing(seconds=3.0, reach=0.45):
    """Left hand sweeps to -y and right to +y: the hands meet in the middle."""
    n = int(seconds * FPS) + 1
    s = np.linspace(0, 1, n)
    s = s * s * (3 - 2 * s)
    left = np.stack([np.zeros(n), -reach * s, np.zeros(n)], 1)
    right = np.stack([np.zeros(n), reach * s, np.zeros(n)], 1)
    return make_episode({"left": left, "right": right})


@pytest.mark.parametrize("name", ["rm75", "acone", "r1pro"])
def test_hands_through_each_other(embodiments, name):
    ep = crossing()
    e = embodiments[name]
    guarded = score_episode(ep, e)
    assert guarded.s_sr <= 15.0, (guarded.raw.min_collision_dist_m, guarded.min_collision_pair)
    pair = guarded.min_collision_pair
    assert pair and {p.split("_")[0] for p in pair} == {"left", "right"}, pair
    free = score_episode(ep, e, ReplayParams(ik=IKParams(collision_avoidance=False)))
    assert free.s_sr == 0.0, free.raw.min_collision_dist_m
    assert free.raw.min_collision_dist_m < guarded.raw.min_collision_dist_m


@pytest.mark.parametrize("name", ["rm75", "acone"])
def test_speeding_up_loses_fidelity(embodiments, name):
    """A 60 deg wrist turn over 1.5 s is tracked; played 8x faster (5.6 rad/s at its peak, over every
    wrist joint's limit) it is not."""
    n = int(1.5 * FPS) + 1
    s = np.linspace(0, 1, n)
    s = s * s * (3 - 2 * s)
    off = np.zeros((n, 3))
    rot = np.radians(60) * s
    slow = make_episode({"right": off}, rot_z_rad=rot)
    fast = make_episode({"right": off}, fps=8 * FPS, rot_z_rad=rot)
    e = embodiments[name]
    rs, rf = score_episode(slow, e), score_episode(fast, e)
    assert rs.s_ef >= 95.0, (rs.s_ef, rs.raw)
    assert rf.s_ef <= rs.s_ef - 15.0, (rf.s_ef, rs.s_ef)
    assert "velocity-limited" in rf.cause, rf.cause


def test_scores_depend_on_the_embodiment(embodiments):
    off = circle(0.12, 3.0)
    ep = make_episode({"left": off, "right": off * [1, -1, 1]})
    S = {n: score_episode(ep, e).S for n, e in embodiments.items()}
    assert len({round(v, 3) for v in S.values()}) >= 2, S


def test_rescore_from_raw_equals_full_rerun(embodiments):
    ep = make_episode({"right": circle(0.1, 2.0)})
    e = embodiments["acone"]
    new = ScoreParams(weights=(0.5, 2.0, 0.5), pos_curve=GCurve(d_min=2, d_max=30, d_scale=80),
                      collision=CollisionMap(d_col_min=0.01, d_col_max=0.08))
    first = score_episode(ep, e)
    rerun = score_episode(ep, e, score_params=new)
    again = rescore(first.raw, new)
    for k in ("s_tc", "s_sr", "s_ef", "S"):
        assert abs(getattr(again, k) - getattr(rerun, k)) <= 1e-9, k
    assert first.raw == rerun.raw  # the replay is deterministic


def test_single_arm_drives_the_configured_arm(embodiments):
    e = embodiments["rm75"]
    ep = make_episode({"right": circle(0.03, 2.0)})
    r = score_episode(ep, e, ReplayParams(keep_diagnostics=True))
    assert "right_desired" in r.diagnostics and "left_desired" not in r.diagnostics
    assert r.max_track_arm == "right"


def test_a_well_tracked_replay_names_its_real_worst_tick(embodiments):
    """Every tick on the curves' plateau (s_ef 100): the cause still names the largest error and
    when it happened, not tick 0 with 0.0 mm."""
    off = circle(0.03, 4.0)
    ep = make_episode({"left": off, "right": off * [1, -1, 1]})
    r = score_episode(ep, embodiments["acone"], ReplayParams(keep_diagnostics=True))
    assert r.s_ef == 100.0 and r.cause.startswith("tracked within")
    d = r.diagnostics
    err = np.stack([d["left_pos_err_m"], d["right_pos_err_m"]], 1)
    k, i = np.unravel_index(np.argmax(err), err.shape)
    assert r.max_track_t_s == pytest.approx(float(d["t_s"][k])) and r.max_track_arm == ("left", "right")[i]
    assert r.max_track_t_s > 0 and f"worst: {1000 * err[k, i]:.1f} mm" in r.cause, r.cause
