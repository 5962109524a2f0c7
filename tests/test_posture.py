"""Self-collision that describes the demonstration: the best clearance a posture can reach with the
TCPs held (vista_core/replay/clearance.py), known answers, and the property that the replay's own
posture is within 5 mm of it wherever s_sr < 50 (labelled cases on three robots)."""

from __future__ import annotations

import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

import robots
from vista_core.replay.clearance import best_clearance
from vista_core.replay.collisions import CollisionMonitor
from vista_core.replay.engine import POSTURE_CHECK_BELOW, score_episode
from vista_core.synth.generate import SynthConfig, synth_episode

from test_replay_scores import crossing

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from placement_search import real_orbslam3  # noqa: E402  (the real trajectory of tests/data, one arm)


@pytest.fixture(scope="module")
def rm75():
    return robots.load("rm75")


def _sample_right_arm(emb, want_pair: tuple[str, str], below_m: float, seed: int = 0):
    """The first random right-arm posture (fixed seed) whose closest pair is ``want_pair`` and
    closer than ``below_m``: (q, distance m)."""
    m = emb.model
    d = mujoco.MjData(m)
    monitor = CollisionMonitor(emb, 0.1)
    arm = emb.arms["right"]
    jid = m.dof_jntid[arm.dof_adr]
    lo, hi = m.jnt_range[jid, 0], m.jnt_range[jid, 1]
    rng = np.random.default_rng(seed)
    for _ in range(2000):
        q = emb.home_qpos.copy()
        q[arm.qpos_adr] = np.clip(q[arm.qpos_adr] + rng.uniform(-1, 1, len(lo)) * 0.3 * (hi - lo), lo, hi)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        dist, idx = monitor(m, d)
        if 0.005 < dist < below_m and tuple(emb.pair_names(tuple(emb.collision_pairs[idx]))) == want_pair:
            return q, float(dist)
    raise AssertionError(f"no posture with {want_pair} under {below_m} m")


def _tcp(emb, q):
    d = mujoco.MjData(emb.model)
    d.qpos[:] = q
    mujoco.mj_kinematics(emb.model, d)
    return d.site_xpos[emb.arms["right"].ee_site_id].copy()


def test_a_redundant_arm_swings_its_elbow_clear_with_the_tcp_held(rm75):
    """rm75's 7th joint: a wrist link close to the forearm can be swung away by the elbow's swivel
    about the shoulder-wrist axis with the TCP pose unchanged (a posture was reachable); a tick's
    velocity budget allows only part of that swing."""
    q, dist = _sample_right_arm(rm75, ("right_link_4", "right_link_7"), 0.015)
    free = best_clearance(rm75, ["right"], q, q, period_s=1.0)
    assert free.start_m == pytest.approx(dist, abs=1e-9)
    assert free.best_m >= dist + 0.02, (dist, free.best_m)  # measured 12.8 -> 56.4 mm
    assert free.tcp_err_m < 1e-3 and np.linalg.norm(_tcp(rm75, free.q) - _tcp(rm75, q)) < 1e-3
    one_tick = best_clearance(rm75, ["right"], q, q, period_s=0.02)
    assert dist <= one_tick.best_m <= free.best_m + 1e-4  # within one 20 ms tick: part of the way


def test_a_folded_elbow_is_forced_by_the_tcp_pose(rm75):
    """link_2 to link_5 across the elbow: their distance is set by the elbow angle, which the
    shoulder-wrist distance -- fixed once the TCP pose is -- determines; no swivel changes it."""
    q, dist = _sample_right_arm(rm75, ("right_link_2", "right_link_5"), 0.03)
    c = best_clearance(rm75, ["right"], q, q, period_s=1.0)
    assert c.best_m == pytest.approx(dist, abs=5e-4), (dist, c.best_m)


@pytest.mark.parametrize("name", ["rm75", "acone", "r1pro"])
def test_the_replays_posture_is_within_5_mm_of_the_best_wherever_s_sr_is_low(name):
    """Labelled cases: hands driven through each other (posture forced: they must meet), the real
    ORB-SLAM3 trajectory of tests/data and synthetic demonstrations; every replay with s_sr < 50 carries the best clearance, never below
    the replay's own (its posture is a candidate) and at most 5 mm above it, and says which."""
    emb = robots.load(name)
    cases = [crossing(), real_orbslam3()] + [synth_episode(seed, SynthConfig(image_size=16)) for seed in range(6)]
    low = 0
    for ep in cases:
        r = score_episode(ep, emb)
        if r.s_sr >= POSTURE_CHECK_BELOW:
            assert r.best_clearance_m is None
            continue
        low += 1
        replay_m = r.raw.min_collision_dist_m
        assert replay_m - 1e-6 <= r.best_clearance_m <= replay_m + 0.005, (ep.episode_id, replay_m, r.best_clearance_m)
        assert "posture forced" in r.cause or "reachable" in r.cause, r.cause
    assert low >= 1, name  # the crossing hands at least: the property was exercised
