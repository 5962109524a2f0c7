"""The compiled tick loop (vista_core/replay/native) against the Python loop it follows.

Both run the same replay; the known answer for the C code is the Python code's own result, to
rounding (the two sum matrix products in different orders): scores within 1e-6 points, distances
and tracking errors within 1e-9 m / 1e-6 deg, the same causes, pairs and per-tick histories.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import robots
from vista_core.episode import ArmTrack, Episode, uniform_timestamps_ns
from vista_core.replay import native
from vista_core.replay.collisions import PairDistances
from vista_core.replay.engine import ReplayParams, score_episode
from vista_core.replay.ik import TickIK
from vista_core.rotations import rotvec_to_quat
from vista_core.synth.generate import SynthConfig, synth_episode

pytestmark = pytest.mark.skipif(native.library() is None, reason="no C compiler: the Python loop runs (tested everywhere else)")


def _circle(seconds: float = 3.0, fps: float = 60.0) -> Episode:
    n = int(seconds * fps) + 1
    t = np.arange(n) / fps
    arms = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        pos = np.array([0.45, sign * 0.2, 0.25]) + 0.06 * np.stack([np.cos(2 * np.pi * t / 3), np.sin(2 * np.pi * t / 3), 0 * t], 1)
        quat = rotvec_to_quat(np.stack([np.zeros(n), np.zeros(n), np.radians(15) * np.sin(2 * np.pi * t / 3)], 1))
        arms[side] = ArmTrack(t_ns=uniform_timestamps_ns(n, fps), position=pos, quat_xyzw=quat, gripper_width=0.05 + 0.03 * np.sin(t))
    return Episode("circle", "test", "synthetic", arms)


def _both(ep: Episode, emb, monkeypatch, params: ReplayParams | None = None):
    monkeypatch.setenv("VISTA_NATIVE", "1")
    fast = score_episode(ep, emb, params)
    monkeypatch.setenv("VISTA_NATIVE", "0")
    ref = score_episode(ep, emb, params)
    monkeypatch.setenv("VISTA_NATIVE", "1")
    return fast, ref


def _same(fast, ref) -> None:
    for k in ("s_tc", "s_sr", "s_ef", "S"):
        assert getattr(fast, k) == pytest.approx(getattr(ref, k), abs=1e-6), k
    a, b = fast.raw, ref.raw
    assert a.min_collision_dist_m == pytest.approx(b.min_collision_dist_m, abs=1e-9)
    assert a.max_track_pos_err_m == pytest.approx(b.max_track_pos_err_m, abs=1e-9)
    assert a.max_track_rot_err_deg == pytest.approx(b.max_track_rot_err_deg, abs=1e-6)
    assert (fast.cause, fast.min_collision_pair, fast.max_track_arm, fast.n_ticks) == (ref.cause, ref.min_collision_pair, ref.max_track_arm, ref.n_ticks)
    # (not min_collision_t_s: an idle arm holds one distance over many ticks, and which of those
    # equal minima comes first is a matter of the last bit)
    assert fast.max_track_t_s == ref.max_track_t_s


@pytest.mark.parametrize("name", ["rm75", "acone", "r1pro"])
def test_the_compiled_loop_scores_as_the_python_loop_on_every_robot(name, monkeypatch):
    emb = robots.load(name)
    # a smooth circle, a synthetic demonstration that comes within 1 cm of a self-collision on
    # rm75 (the avoidance rows and the clearance term in both QPs), and one arm only
    eps = [_circle(), synth_episode(1, SynthConfig(image_size=16)), synth_episode(3, SynthConfig(image_size=16, arms=("right",)))]
    for ep in eps:
        fast, ref = _both(ep, emb, monkeypatch)
        _same(fast, ref)
        assert fast.timing_s["physics"] > 0 and fast.timing_s["ik"] > 0 and fast.timing_s["collision"] > 0


def test_the_avoidance_constraint_binds_in_the_compiled_loop_as_in_python(monkeypatch):
    emb = robots.load("rm75")
    fast, ref = _both(synth_episode(1, SynthConfig(image_size=16)), emb, monkeypatch)
    _same(fast, ref)
    # the avoidance keeps the pair at d_min = 1 cm to within a millimetre: the rows were live
    assert 0.009 < fast.raw.min_collision_dist_m < 0.0105


def test_the_compiled_loop_keeps_the_same_per_tick_history(monkeypatch):
    emb = robots.load("acone")
    params = ReplayParams(keep_diagnostics=True)
    fast, ref = _both(_circle(2.0), emb, monkeypatch, params)
    _same(fast, ref)
    for key in ("qpos", "q_cmd", "min_pair_distance_m", "left_reached", "right_pos_err_m"):
        np.testing.assert_allclose(fast.diagnostics[key], ref.diagnostics[key], atol=1e-9, err_msg=key)
    assert (fast.diagnostics["ik_converged"] == ref.diagnostics["ik_converged"]).all()
    assert (fast.diagnostics["min_pair"] == ref.diagnostics["min_pair"]).all()


def test_the_compiled_ik_solves_one_arm_and_keeps_the_others_target(monkeypatch):
    # diagnose() re-solves one arm of a two-arm IK: only that arm's target changes and is checked
    emb = robots.load("rm75")
    target = (np.array([0.45, -0.2, 0.3]), np.array([1.0, 0.0, 0.0, 0.0]))
    other = (np.array([0.45, 0.2, 0.25]), np.array([1.0, 0.0, 0.0, 0.0]))
    results = []
    for flag in ("1", "0"):
        monkeypatch.setenv("VISTA_NATIVE", flag)
        ik = TickIK(emb, ["left", "right"], 0.02, velocity_limited=False)
        assert (ik.native is not None) == (flag == "1")
        ik.solve({"left": other, "right": target}, emb.home_qpos, max_iters=100)
        results.append(ik.solve({"right": (target[0] + [0, 0, 0.05], target[1])}, emb.home_qpos, max_iters=60))
    fast, ref = results
    assert set(fast.pos_err_m) == {"right"} and fast.converged == ref.converged and fast.iterations == ref.iterations
    np.testing.assert_allclose(fast.q, ref.q, atol=1e-9)
    assert fast.pos_err_m["right"] == pytest.approx(ref.pos_err_m["right"], abs=1e-12)


def test_every_pair_every_tick_gives_the_same_scores_in_the_compiled_loop(monkeypatch):
    emb = robots.load("rm75")
    ep = synth_episode(1, SynthConfig(image_size=16))
    skipping = score_episode(ep, emb)
    with PairDistances.every_pair():
        every = score_episode(ep, emb)
    _same(skipping, every)


def test_without_a_compiler_the_python_loop_runs_and_says_why(tmp_path):
    code = ("import logging, robots; logging.basicConfig(level=logging.INFO, format='%(message)s');"
            "from vista_core.replay import native; from vista_core.replay.ik import TickIK;"
            "assert native.library() is None; emb = robots.load('rm75');"
            "assert TickIK(emb, ['right'], 0.02).native is None; print('python loop')")
    env = {**os.environ, "VISTA_NATIVE_DIR": str(tmp_path / "native"), "CC": "no-such-compiler"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120,
                       cwd=Path(__file__).resolve().parents[1])
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "python loop"
    assert "compiled replay loop unavailable (no C compiler ('no-such-compiler' from CC)); using the Python loop" in p.stderr
    assert not list((tmp_path / "native").glob("*.so")) if (tmp_path / "native").exists() else True


def test_a_cache_folder_that_cannot_be_made_is_a_one_line_note_for_the_set_up(tmp_path):
    # setup-env runs this under `set -e`: no compiled loop is a note, not a failed set-up
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    env = {**os.environ, "VISTA_NATIVE_DIR": str(blocker / "native")}
    p = subprocess.run([sys.executable, "-m", "vista_core.replay.native"], capture_output=True, text=True, env=env, timeout=120,
                       cwd=Path(__file__).resolve().parents[1])
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    (line,) = p.stderr.strip().splitlines()
    assert line.startswith("compiled replay loop not built (") and line.endswith("the Python loop will run"), line


def test_the_library_is_built_once_per_source_and_mujoco_version(tmp_path, monkeypatch):
    monkeypatch.setenv("VISTA_NATIVE_DIR", str(tmp_path))
    path = native.build()
    assert path.parent == tmp_path and path.name.startswith("tickloop-") and path.stat().st_size > 0
    mtime = path.stat().st_mtime_ns
    assert native.build() == path and path.stat().st_mtime_ns == mtime  # there: not rebuilt
    assert path.stat().st_mode & 0o755 == 0o755  # other users (a container's) load it too
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left behind
