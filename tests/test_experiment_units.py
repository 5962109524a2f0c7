"""The score-controlled experiment's parts with known answers: the subsets, the per-tick measures,
the bootstrap intervals and the verdict line, the alignment as a frame map, and closed-loop
rollouts of scripted policies on the MuJoCo robot (a policy that holds still; one that asks for a
pose 0.6 m beyond the arm's reach)."""

from __future__ import annotations

import numpy as np
import pytest

import robots
from robots.sim_robot import MujocoSimRobot
from vista_core.catalog.select import Selected
from vista_core.experiment.measures import (bootstrap_mean, difference, paired_difference, progress_curve, rollout_measures,
                                            summarise, t_interval, tick_errors, verdict)
from vista_core.experiment.rollout import RolloutStart, desired_as_episode, run_rollout
from vista_core.experiment.subsets import TooFewEpisodes, split
from vista_core.replay.alignment import DemoFrame, align
from vista_core.synth.strained import ArmKinematics, StrainedCorpus


def _sel(i: int, s: float) -> Selected:
    return Selected(f"ep{i:03d}", f"h{i}", "src", "umi_zarr", s)


def test_split_takes_the_extremes_holds_out_first_and_is_seeded():
    eps = [_sel(i, float((i * 37) % 100)) for i in range(40)]
    sp = split(eps, 8, 6, seed=3)
    held = {e.episode_id for e in sp.heldout}
    assert len(held) == 6
    pool = [e for e in eps if e.episode_id not in held]
    by_s = sorted(pool, key=lambda e: (e.score, e.episode_id))
    assert [e.episode_id for e in sp.subsets["low"]] == [e.episode_id for e in by_s[:8]]
    assert {e.episode_id for e in sp.subsets["high"]} == {e.episode_id for e in by_s[-8:]}
    a, b = ({e.episode_id for e in sp.subsets[k]} for k in ("random_a", "random_b"))
    assert len(a) == len(b) == 8 and not a & b  # disjoint where the pool allows
    for k in sp.subsets:  # no policy trains on a held-out start
        assert not held & {e.episode_id for e in sp.subsets[k]}
    assert split(eps, 8, 6, seed=3) == sp and split(eps, 8, 6, seed=4) != sp
    reps = split(eps, 8, 6, seed=3, replicates=3)
    assert reps.replicates == 3 and reps.heldout == sp.heldout and reps.subsets == sp.subsets  # replicate 0 as one run's
    for k in ("low", "high"):  # the extremes are the same episodes in every replicate
        assert all(d == sp.subsets[k] for d in reps.draws[k])
    for k in ("random_a", "random_b"):  # the random subsets are drawn afresh, never from the held-out starts
        ids = [tuple(e.episode_id for e in d) for d in reps.draws[k]]
        assert len(set(ids)) == 3 and not held & {e for d in ids for e in d}
    for r in range(3):
        assert not {e.episode_id for e in reps.draws["random_a"][r]} & {e.episode_id for e in reps.draws["random_b"][r]}
    with pytest.raises(TooFewEpisodes, match="at least 2 x 20 \\+ 6"):
        split(eps, 20, 6, seed=0)


def test_tick_errors_on_analytic_poses():
    T = 10
    q = np.tile([0.0, 0.0, 0.0, 1.0], (T, 1))
    half = np.radians(2.0) / 2  # 2 deg about z
    q2 = np.tile([0.0, 0.0, np.sin(half), np.cos(half)], (T, 1))
    des = np.hstack([np.zeros((T, 3)), q])
    rea = np.hstack([np.tile([0.003, 0.0, 0.004], (T, 1)), q2])  # 5 mm off
    pos, rot = tick_errors(des, rea)
    assert np.allclose(pos, 5.0) and np.allclose(rot, 2.0)
    rea[:5, 3:] = q[:5]  # half the ticks within 5 mm and 1 deg (5 mm is within)
    m = rollout_measures(des, rea, ik_failures=1, clamps=2, s_ef=90.0, S=80.0, bins=2)
    assert m["within_share"] == 0.5 and m["pos_err_mm"] == pytest.approx(5.0) and m["rot_err_deg"] == pytest.approx(1.0)
    assert m["rot_curve_deg"] == pytest.approx([0.0, 2.0]) and m["ticks"] == T
    assert tick_errors(des, rea)[1][0] == 0.0 and tick_errors(des, np.hstack([rea[:, :3], -q2]))[1] == pytest.approx(2.0)  # q, -q: one rotation


def test_progress_curve_bins_by_normalised_progress():
    assert progress_curve(np.arange(11.0), bins=2) == pytest.approx([2.0, 7.5])  # k/10 < 0.5: 0..4; then 5..10
    assert progress_curve(np.array([3.0]), bins=2)[0] == 3.0


def test_bootstrap_interval_and_difference():
    c = bootstrap_mean([2.0] * 10)
    assert c == {"mean": 2.0, "lo": 2.0, "hi": 2.0, "n": 10}
    rng = np.random.default_rng(0)
    x = rng.normal(10.0, 1.0, 200)
    b = bootstrap_mean(x)
    se = x.std(ddof=1) / np.sqrt(x.size)  # the normal-theory interval, which the bootstrap approaches
    assert b["lo"] == pytest.approx(x.mean() - 1.96 * se, abs=0.35 * se) and b["hi"] == pytest.approx(x.mean() + 1.96 * se, abs=0.35 * se)
    d = difference(x + 3.0, x)  # 3 apart: the interval is about 3 +- 1.96 sqrt(2) se
    assert d["mean"] == pytest.approx(3.0) and d["excludes_zero"]
    assert d["hi"] - d["lo"] == pytest.approx(2 * 1.96 * np.sqrt(2) * se, rel=0.2)
    noise = difference(x[:100], x[100:])  # two halves of one sample
    assert not noise["excludes_zero"] and noise["lo"] < 0 < noise["hi"]
    assert difference([], [1.0])["n"] == 0


def test_t_interval_and_paired_difference_by_hand():
    t = t_interval([1.0, 2.0, 3.0])  # mean 2, sd 1, se 1/sqrt(3), t(0.975, 2) = 4.3027
    assert t["mean"] == 2.0 and t["n"] == 3
    assert t["lo"] == pytest.approx(2.0 - 4.302653 / np.sqrt(3), abs=1e-5) and t["hi"] == pytest.approx(2.0 + 4.302653 / np.sqrt(3), abs=1e-5)
    one = t_interval([5.0])
    assert one["mean"] == 5.0 and one["lo"] != one["lo"]  # no interval from one value
    clipped = t_interval([0.0, 0.0, 3.0], (0.0, None))  # mean 1, sd sqrt(3): 1 -+ 4.3027, a count's mean is >= 0
    assert clipped["lo"] == 0.0 and clipped["hi"] == pytest.approx(1.0 + 4.302653, abs=1e-5)
    shares = [_rolls([1.0]) for _ in range(3)]
    for rep, w in zip(shares, (1.0, 1.0, 0.4)):
        rep[0]["within_share"] = w
    row = summarise({"low": shares, "high": shares})["table"]["low"]["within_share"]
    assert row["mean"] == pytest.approx(0.8) and row["hi"] == 1.0 and row["lo"] < 0.8  # unclipped hi = 1.66
    # replicate means: a = (11, 12, 16), b = (10, 10, 12) -> d = (1, 2, 4): mean 7/3, sd 1.5275
    a = [_rolls([10.0, 12.0]), _rolls([12.0]), _rolls([15.0, 17.0])]
    b = [_rolls([10.0]), _rolls([9.0, 11.0]), _rolls([12.0])]
    d = paired_difference(a, b)
    sd = np.std([1.0, 2.0, 4.0], ddof=1)
    assert d["values"] == [1.0, 2.0, 4.0] and d["mean"] == pytest.approx(7 / 3)
    assert d["lo"] == pytest.approx(7 / 3 - 4.302653 * sd / np.sqrt(3), abs=1e-5) and not d["excludes_zero"]  # lo = -1.46
    tight = paired_difference([_rolls([11.0]), _rolls([12.1]), _rolls([13.0])], [_rolls([10.0]), _rolls([11.0]), _rolls([12.0])])
    assert tight["excludes_zero"] and tight["lo"] > 0
    assert not paired_difference([_rolls([3.0])], [_rolls([1.0])])["excludes_zero"]  # one replicate: no interval, no claim


def _rolls(errs):
    return [{"pos_err_mm": e, "rot_err_deg": 0.0, "pos_err_max_mm": e, "within_share": 1.0, "s_ef": 100.0, "S": 100.0,
             "ik_failures": 0, "clamps": 0, "pos_curve_mm": [e, e], "rot_curve_deg": [0.0, 0.0]} for e in errs]


def test_verdict_names_each_outcome_and_never_a_tuned_threshold():
    base = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    ok = summarise({"low": [_rolls([b + 20 for b in base])], "high": [_rolls(base)], "random_a": [_rolls(base)],
                    "random_b": [_rolls(base[::-1])]})
    v = verdict(ok)
    assert v.startswith("the high-S policy tracks better") and "the random control holds" in v
    assert ok["interval"] == "rollouts" and "one training run per subset" in v
    flat = summarise({"low": [_rolls(base)], "high": [_rolls(base[::-1])], "random_a": [_rolls(base)], "random_b": [_rolls(base)]})
    assert verdict(flat).startswith("high and low do NOT separate")
    bad = summarise({"low": [_rolls([b + 20 for b in base])], "high": [_rolls(base)], "random_a": [_rolls([b + 9 for b in base])],
                     "random_b": [_rolls(base)]})
    assert "the random control FAILS" in verdict(bad)
    assert ok["curves"]["low"]["pos_curve_mm"]["mean"] == pytest.approx([23.5, 23.5])
    # three training runs per subset: the intervals are over them (t, paired by replicate)
    three = summarise({"low": [_rolls([20.0, 22.0]), _rolls([23.0]), _rolls([21.0])],
                       "high": [_rolls([1.0, 3.0]), _rolls([2.5]), _rolls([1.5])],
                       "random_a": [_rolls([8.0]), _rolls([12.0]), _rolls([9.0])],
                       "random_b": [_rolls([10.0]), _rolls([9.0]), _rolls([11.0])]})
    assert three["replicates"] == 3 and three["interval"] == "training runs"
    assert three["table"]["low"]["pos_err_mm"]["values"] == [21.0, 23.0, 21.0]
    assert three["differences"]["low_minus_high"]["values"] == [19.0, 20.5, 19.5]
    assert three["differences"]["random_a_minus_random_b"]["values"] == [-2.0, 3.0, -2.0]
    v3 = verdict(three)
    assert v3.startswith("the high-S policy tracks better") and "the random control holds" in v3 and "over 3 training runs" in v3
    assert three["curves"]["low"]["pos_curve_mm"]["mean"] == pytest.approx([21.5, 21.5])  # every rollout of every run
    with pytest.raises(ValueError, match="same number"):
        summarise({"low": [_rolls(base)], "high": [_rolls(base), _rolls(base)]})


@pytest.fixture(scope="module")
def rm75():
    return robots.load("rm75")


def test_demo_frame_is_the_replays_alignment(rm75):
    ep = StrainedCorpus(rm75, image_size=16).episode(5, "none")
    arm = ep.arms["right"]
    frame = DemoFrame(rm75, "right", arm.position[0], arm.quat_xyzw[0])
    traj = align(ep, rm75, control_hz=30.0)  # the episode is at 30 Hz: the grid is its own samples
    p, q = frame.to_robot(arm.position, arm.quat_xyzw)
    n = traj.arms["right"].position.shape[0]
    assert np.allclose(p[:n], traj.arms["right"].position, atol=1e-9)
    qa = traj.arms["right"].quat_wxyz[:, [1, 2, 3, 0]]
    assert np.allclose(np.abs(np.sum(q[:n] * qa, axis=1)), 1.0, atol=1e-9)
    back_p, back_q = frame.to_demo(p, q)
    assert np.allclose(back_p, arm.position) and np.allclose(np.abs(np.sum(back_q * arm.quat_xyzw, axis=1)), 1.0)
    home_p, _ = rm75.home_tcp("right")
    assert np.allclose(p[0], home_p)


class _Hold:
    """A scripted policy: the chunk is the observed state, H times (stand still)."""

    horizon = 8

    def infer(self, observations):
        return [np.repeat(np.asarray(o["state"], float)[None], self.horizon, 0) for o in observations]


class _Beyond(_Hold):
    """Asks for the start pose moved 0.6 m along +x (far out of the arm's reach)."""

    def __init__(self, start: RolloutStart):
        self.target = np.concatenate([start.position + [0.6, 0.0, 0.0], start.quat_xyzw, [0.04]])

    def infer(self, observations):
        return [np.repeat(self.target[None], self.horizon, 0) for _ in observations]


def test_closed_loop_rollouts_of_scripted_policies(rm75):
    from vista_core.replay.engine import ReplayParams, score_episode

    ep = StrainedCorpus(rm75, image_size=16).episode(5, "none")
    arm = ep.arms["right"]
    start = RolloutStart(ep.episode_id, arm.position[0], arm.quat_xyzw[0], 0.04, ep.task)
    hold = run_rollout(_Hold(), MujocoSimRobot("rm75", control_hz=30.0), start, fps=30.0, ticks=45)
    pos, rot = tick_errors(hold.desired, hold.reached)
    assert pos.max() < 1.0 and rot.max() < 0.2 and not hold.clamped.any()  # it holds the home TCP
    home_p, _ = rm75.home_tcp("right")
    assert np.allclose(hold.reached[:, :3], home_p, atol=1e-3)
    far = run_rollout(_Beyond(start), MujocoSimRobot("rm75", control_hz=30.0), start, fps=30.0, ticks=45)
    pos, _ = tick_errors(far.desired, far.reached)
    assert far.clamped[:5].all()  # a 0.6 m jump: the clamp cuts every early target to 3 cm
    # the pose (with its orientation) is held only 0.21 m out along +x; trading orientation the
    # arm gets a little further, never to the target
    reach = ArmKinematics(rm75, "right").reach_along(home_p, np.array([1.0, 0.0, 0.0]), rm75.home_tcp("right")[1], 0.0)
    assert reach == pytest.approx(0.21, abs=0.01) and pos[-1] > 200.0
    assert np.linalg.norm(far.reached[-1, :3] - home_p) > 0.1  # but the robot did move towards it
    desired = desired_as_episode(far, start)
    assert np.allclose(desired.arms["right"].position[1:], far.frame.to_demo(far.desired[:, :3], far.desired[:, 3:])[0])
    assert score_episode(desired, rm75, ReplayParams()).s_ef < 60 < score_episode(desired_as_episode(hold, start), rm75).s_ef


def test_strained_demonstrations_carry_what_the_robot_measures(rm75):
    """Each kind's ground truth against the replay's own scores and the arm's kinematics."""
    from vista_core.replay.engine import ReplayParams, score_episode
    from vista_core.synth.truth import episode_truth

    gen = StrainedCorpus(rm75, image_size=16)
    home_p, _ = rm75.home_tcp("right")
    got = {}
    for kind in ("none", "reach", "speed", "posture"):
        ep = gen.episode(11, kind)
        st = ep.metadata["strain"]
        assert episode_truth(ep)["strain"] == st and st["kind"] == kind  # the sidecar carries it
        got[kind] = (st, score_episode(ep, rm75, ReplayParams()))
        arm = ep.arms["right"]
        p, _ = DemoFrame(rm75, "right", arm.position[0], arm.quat_xyzw[0]).to_robot(arm.position, arm.quat_xyzw)
        assert np.allclose(gen.frame.to_robot(arm.position[:1], arm.quat_xyzw[:1])[0], home_p)  # written at home
        assert np.linalg.norm(p - home_p, axis=1).max() >= st["place_m"] - 1e-6  # the path gets to the place point
    st, sc = got["none"]
    assert st["min_clearance_m"] >= 0.045 and 0.25 * 0.98 <= st["peak_joint_speed"] <= 0.5 * 1.02
    assert sc.s_sr == 100.0 and sc.s_ef == 100.0  # well within: the replay tracks it exactly
    st, sc = got["reach"]
    assert st["place_m"] == pytest.approx(st["reach_m"] + st["margin_m"], abs=1e-3) and 0.06 <= st["margin_m"] <= 0.18
    # the same layout (seed): the normal place point lies on the same ray, inside the reach
    assert got["none"][0]["reach_m"] == st["reach_m"] and got["none"][0]["place_m"] < st["reach_m"]
    assert sc.s_ef < 60.0  # the replay cannot follow it out there
    st, sc = got["speed"]
    assert 1.5 * 0.98 <= st["speed_factor"] <= 3.0 * 1.02 and st["speed_factor"] == st["peak_joint_speed"]
    assert sc.s_ef < got["none"][1].s_ef
    st, sc = got["posture"]
    assert st["min_clearance_m"] <= 0.015 + 0.003 and sc.s_sr < 50.0 and st["pair"] is not None
    # the recorded video is rendered on the recorded poses
    ep = gen.episode(11, "none")
    img = ep.cameras["right_wrist"].frames.read([0])[0]
    cam = ep.cameras["right_wrist"].frames
    assert np.array_equal(img, cam.camera.render(cam.scene, ep.arms["right"].position[0], ep.arms["right"].quat_xyzw[0]))
