"""Causes from the same replay they explain (known answers, a property over labelled cases).

A cause's "N mm short even without a time limit" comes from holding the worst tick's target from
the replay's own configuration there (:func:`vista_core.replay.engine.hold_target`), so it can
never exceed the replay's own error: quasi-static shortfall <= the replay's worst error + 1 mm, on
every labelled case below (out of reach by a known margin along each axis, far beyond reach, too
fast for the joints, executable) and on every robot.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import robots
from vista_core.episode import ArmTrack, Episode, uniform_timestamps_ns
from vista_core.replay.engine import hold_target, score_episode
from vista_core.replay.ik import TickIK
from vista_core.replay.room import sweep
from vista_core.synth.feasible import faster, joint_space_motion

from test_verdicts import line  # noqa: E402  (tests/ is on sys.path under pytest)

ROBOTS = ("rm75", "acone", "r1pro")
SHORT = re.compile(r"(\d+) mm / (\d+) deg short even without a time limit")


@pytest.fixture(scope="module")
def embodiments():
    return {n: robots.load(n) for n in ROBOTS}


def far_beyond(n: int = 166) -> Episode:
    """A handheld-like wander of +-0.5 m on one arm: far beyond any arm's reach."""
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, n)
    path = np.stack([np.sin(2 * np.pi * (t * f + p)) for f, p in zip(rng.uniform(0.5, 1.5, 3), rng.uniform(0, 1, 3))], 1) * 0.5
    return Episode("far", "mem", "synthetic", {"right": ArmTrack(t_ns=uniform_timestamps_ns(n, 60.0), position=path,
                                                                 quat_xyzw=np.tile([0, 0, 0, 1.0], (n, 1)), gripper_width=np.full(n, 0.05))})


def shortfall_mm(cause: str) -> float | None:
    m = SHORT.search(cause)
    return None if m is None else float(m.group(1))


def labelled_cases(emb) -> dict[str, Episode]:
    """Out of reach by a known margin (past the home's own room along +x, and 0.2 / 0.5 m beyond
    0.3 m lines on the other axes), far beyond reach, too fast for the joints (a feasible motion 4x
    faster), and executable (that motion as recorded)."""
    reach, _ = sweep(emb, "left", "+x", step_m=0.01, max_m=1.2)
    cases = {f"+x room+{extra}": line(np.array([1.0, 0, 0]), reach + extra, 0.1) for extra in (0.05, 0.2)}
    for axis, d in (("+y", (0, 1, 0)), ("+z", (0, 0, 1)), ("-z", (0, 0, -1))):
        for extra in (0.2, 0.5):
            cases[f"{axis} 0.3+{extra}"] = line(np.array(d, float), 0.3 + extra, 0.1)
    cases["far beyond"] = far_beyond()
    ok, _ = joint_space_motion(emb, 0, speed_frac=0.4)
    cases["executable"] = ok
    cases["4x too fast"] = faster(ok, 4.0)
    return cases


@pytest.mark.parametrize("name", ROBOTS)
def test_a_causes_shortfall_never_exceeds_the_replays_own_error(embodiments, name):
    emb = embodiments[name]
    out_of_reach = 0
    for label, ep in labelled_cases(emb).items():
        r = score_episode(ep, emb)
        worst_mm = 1000 * r.raw.max_track_pos_err_m
        short = shortfall_mm(r.cause)
        if short is not None:
            out_of_reach += 1
            assert short <= worst_mm + 1.0, (label, short, worst_mm, r.cause)
        if label == "executable":
            assert r.cause.startswith("tracked within 5 mm"), (label, r.cause)
        if label == "far beyond":
            assert short is not None and short >= 100.0, (label, r.cause)  # hundreds of mm beyond any arm
    assert out_of_reach >= 3, name  # the property was exercised, not vacuous


def test_holding_a_target_starts_where_the_replay_stood_and_only_improves(embodiments):
    """From a configuration whose TCP is 8 cm from a reachable target, holding it converges within
    the IK's tolerance (no time limit), and the best error is never above the starting one; a
    target 2 m away stays about as short as the arm can stretch, never more than at the start."""
    import mujoco

    emb = embodiments["rm75"]
    ik = TickIK(emb, ["left", "right"], 1 / 50.0)
    site = emb.arms["right"].ee_site_id
    d = mujoco.MjData(emb.model)
    d.qpos[:] = emb.home_qpos
    mujoco.mj_kinematics(emb.model, d)
    home_pos = d.site_xpos[site].copy()
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, d.site_xmat[site])
    near = (home_pos + [0.0, 0.0, 0.08], quat)
    pos, rot, q = hold_target(ik, "right", near, emb.home_qpos)
    assert pos < 1e-3 and rot < 0.5, (pos, rot)
    far = (home_pos + [2.0, 0.0, 0.0], quat)
    start = float(np.linalg.norm(home_pos - far[0]))
    pos, rot, q = hold_target(ik, "right", far, emb.home_qpos)
    assert 1.0 < pos <= start, (pos, start)
    d.qpos[:] = q
    mujoco.mj_kinematics(emb.model, d)
    assert float(np.linalg.norm(d.site_xpos[site] - far[0])) == pytest.approx(pos, abs=1e-9)  # q is the reported best



def test_a_real_orbslam3_trajectory_gets_a_cause_its_own_diagnostics_bear_out(tmp_path, embodiments):
    """A real ORB-SLAM3 camera trajectory (tests/data/README.md: 139 rows at 30 Hz, the camera
    travelling 0.82 m, ending 0.59 m from its start) laid out as a UMI demo folder --
    ``camera_trajectory.csv`` as UMI's ORB-SLAM3 writes it, beside a video of one frame per row --
    read, pre-checked and replayed on each robot at home: a cause's shortfall is never above the
    worst error of the replay's own per-tick diagnostics + 1 mm (before: rm75 "860 mm short"
    against a worst of 220 mm, acone 425 against 209; now 192 and 205)."""
    from pathlib import Path

    from test_formats_conformance import frames, one, orbslam3_csv

    from vista_core.precheck import precheck
    from vista_core.replay.engine import ReplayParams
    from vista_core.video import write_video

    rows = np.loadtxt(Path(__file__).parent / "data" / "orbslam3_camera_trajectory_rgbd.txt")
    assert rows.shape == (139, 8)
    demo = tmp_path / "demos" / "demo_C0001_2024.10.05_08.00.00.000000"
    csv = orbslam3_csv(demo / "camera_trajectory.csv", (rows[:, 0] - rows[0, 0]) / 1e9, rows[:, 1:4], rows[:, 4:8], fps=30.0)
    write_video(demo / "raw_video.mp4", frames(len(rows)), 30)
    ep = one(csv.parent.parent.parent)
    assert precheck(ep).passed
    causes = {}
    for name in ROBOTS:
        r = score_episode(ep, embodiments[name], ReplayParams(keep_diagnostics=True))
        worst_mm = 1000 * max(r.diagnostics[f"{a}_pos_err_m"].max() for a in ep.arms)
        short = shortfall_mm(r.cause)
        assert short is None or short <= worst_mm + 1.0, (name, r.cause, worst_mm)
        causes[name] = short
    assert causes["rm75"] is not None, causes  # out of reach at rm75's home: the property is exercised
