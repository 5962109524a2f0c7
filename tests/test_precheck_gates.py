"""Pre-check gates on hand-built episodes with known answers, plus timestamp properties."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vista_core.episode import ArmTrack, ArrayFrames, CameraStream, Episode, LoadFailure, seconds_to_ns, uniform_timestamps_ns
from vista_core.precheck import PrecheckConfig, precheck

FPS = 30.0


def arm(n=60, fps=FPS, **kw):
    t = uniform_timestamps_ns(n, fps)
    pos = np.stack([np.linspace(0.4, 0.5, n), np.zeros(n), np.full(n, 0.2)], 1)
    quat = np.tile([1.0, 0, 0, 0], (n, 1))
    base = dict(t_ns=t, position=pos, quat_xyzw=quat, gripper_width=np.full(n, 0.05))
    base.update(kw)
    return ArmTrack(**base)


def episode(arms=None, cameras=None, fmt="fastumi_hdf5"):
    arms = arms or {"right": arm()}
    if cameras is None:
        cameras = {f"{k}_wrist": CameraStream(ArrayFrames(np.zeros((a.n_samples, 4, 4, 3), np.uint8)), a.t_ns) for k, a in arms.items()}
    # the reader says which streams its format holds: a SLAM csv has no gripper
    return Episode("ep", "mem", fmt, arms, cameras, expects=("video",) if fmt == "slam_csv" else ("gripper", "video"))


def reasons(ep, **cfg):
    return precheck(ep, PrecheckConfig(**cfg)).reasons


def test_clean_passes():
    r = precheck(episode())
    assert r.passed and r.reasons == [] and r.n_samples == 60
    assert abs(r.duration_s - 59 / 30) < 1e-6  # reported to the microsecond


def test_gap_just_over_and_under_limit():
    t = uniform_timestamps_ns(60, FPS)
    t_over = t.copy(); t_over[30:] += seconds_to_ns(0.10 - 1 / FPS) + 1_000_000  # interval 0.101 s
    t_under = t.copy(); t_under[30:] += seconds_to_ns(0.10 - 1 / FPS) - 1_000_000  # 0.099 s
    assert reasons(episode({"right": arm(t_ns=t_over)})) == ["pose_gap"]
    assert reasons(episode({"right": arm(t_ns=t_under)})) == []


def test_gripper_gap_on_own_clock():
    a = arm()
    gt = a.t_ns.copy()
    keep = np.r_[0:20, 28:60]  # 9 periods = 0.30 s
    a2 = arm(gripper_width=a.gripper_width[keep], gripper_t_ns=gt[keep])
    assert reasons(episode({"right": a2})) == ["gripper_gap"]


def test_non_finite_and_bad_quaternion_and_short():
    a = arm(); a.position[10] = np.nan
    assert reasons(episode({"right": a})) == ["non_finite"]
    b = arm(); b.quat_xyzw[5] *= 1.02
    assert reasons(episode({"right": b})) == ["bad_quaternion"]
    assert reasons(episode({"right": b}), quat_norm_tol=0.05) == []
    assert reasons(episode({"right": arm(n=9)})) == ["too_short"]
    assert reasons(episode({"right": arm(n=25)})) == ["too_short"]  # 0.8 s < 1 s
    assert reasons(episode({"right": arm(n=25)}), min_duration_s=0.5) == []


def test_tracking_flags_and_jumps():
    ok = np.ones(60, bool); ok[20:22] = False  # 2 samples: run 0.1 s, 3.3 %
    assert reasons(episode({"right": arm(tracking_ok=ok)}, fmt="slam_csv")) == []
    ok[20:25] = False  # run 0.2 s
    assert reasons(episode({"right": arm(tracking_ok=ok)}, fmt="slam_csv")) == ["tracking_lost"]
    a = arm(); a.position[30:] += [0.2, 0, 0]  # 0.2 m in 1/30 s = 6 m/s
    assert reasons(episode({"right": a})) == ["tracking_lost"]
    # lost samples with garbage poses are judged by the tracking gate alone
    ok2 = np.ones(60, bool); ok2[10:20] = False
    c = arm(tracking_ok=ok2); c.quat_xyzw[10:20] = 0.0; c.position[10:20] = np.nan
    assert reasons(episode({"right": c}, fmt="slam_csv")) == ["tracking_lost"]


def test_missing_and_mismatched_streams():
    assert reasons(episode({"right": arm(gripper_width=None)})) == ["missing_stream"]
    assert reasons(episode({"right": arm(gripper_width=None)}), require_gripper=False) == []
    assert reasons(episode({"right": arm(gripper_width=None)}, fmt="slam_csv")) == []  # format has no gripper
    assert reasons(episode(cameras={})) == ["missing_stream"]
    a = arm()
    short = CameraStream(ArrayFrames(np.zeros((55, 4, 4, 3), np.uint8)), a.t_ns)
    assert reasons(episode({"right": a}, {"right_wrist": short})) == ["length_mismatch"]
    b = arm(); b.position = b.position[:50]
    assert reasons(episode({"right": b})) == ["length_mismatch"]


def test_arms_overlap():
    left, right = arm(n=90), arm(n=90)
    right.t_ns = right.t_ns + seconds_to_ns(1.0)  # overlap 2 s of 4 s
    ep = episode({"left": left, "right": right})
    assert reasons(ep) == ["arms_not_overlapping"]
    assert reasons(ep, min_arm_overlap=0.4) == []


def test_load_failure_becomes_failed_result():
    r = precheck(LoadFailure("x", "/p", "fastumi_hdf5", "unreadable_file", "boom"))
    assert not r.passed and r.reasons == ["unreadable_file"] and "boom" in r.details[0]


def test_details_say_where_and_how_much():
    t = uniform_timestamps_ns(60, FPS); t[30:] += seconds_to_ns(0.2)
    r = precheck(episode({"right": arm(t_ns=t)}))
    assert r.reasons == ["pose_gap"]
    assert "0.233s gap after t=0.967s" in r.details[0] and "limit 0.100s" in r.details[0]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(1, 40_000_000), min_size=11, max_size=80), st.data())
def test_monotonic_iff_no_nonpositive_step(steps, data):
    """timestamps_not_monotonic is reported exactly when some step is <= 0."""
    steps = np.array(steps, dtype=np.int64)
    if data.draw(st.booleans()):
        k = data.draw(st.integers(0, len(steps) - 1))
        steps[k] = data.draw(st.integers(-40_000_000, 0))
    t = np.concatenate([[0], np.cumsum(steps)])
    a = arm(n=t.size, t_ns=t)
    r = precheck(episode({"right": a}), PrecheckConfig(max_pose_gap_s=1.0, min_duration_s=0, max_speed_m_s=1e9, max_angular_speed_deg_s=1e9))
    assert ("timestamps_not_monotonic" in r.reasons) == bool((steps <= 0).any())
    # a gap is only judged on a monotonic clock
    if (steps <= 0).any():
        assert "pose_gap" not in r.reasons


@given(st.lists(st.floats(0, 1e5, allow_nan=False), min_size=1, max_size=50))
def test_seconds_to_ns_round_trip(ts):
    ns = seconds_to_ns(ts)
    assert ns.dtype == np.int64
    np.testing.assert_allclose(ns / 1e9, ts, atol=1e-9, rtol=0)


@given(st.integers(2, 500), st.floats(1, 240))
def test_uniform_timestamps_strictly_increasing(n, fps):
    t = uniform_timestamps_ns(n, fps)
    assert (np.diff(t) > 0).all() and t[0] == 0
    assert abs(t[-1] / 1e9 - (n - 1) / fps) < 1e-9
