"""`vista why`: the verdict explained -- what limited it, where, by how much, what would fix it --
every number from the replay (known answers on constructed cases, the CLI on a real trajectory)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import robots
from vista_core.replay.engine import ReplayParams, score_episode
from vista_core.replay.room import sweep
from vista_core.replay.why import explain
from vista_core.synth.feasible import faster, joint_space_motion

from test_causes import line


@pytest.fixture(scope="module")
def acone():
    return robots.load("acone")


def test_an_executable_motion_has_nothing_to_fix_and_a_jumpy_recording_is_named(acone):
    ep, _ = joint_space_motion(acone, 1, speed_frac=0.4)
    out = explain(ep, acone)
    assert out.limit == "none" and out.lines[-1].startswith("nothing limits it") and out.fix == {}
    jumpy, _ = joint_space_motion(acone, 0, speed_frac=0.4)  # its largest sample step: 10 mm (s_tc 94.8)
    out = explain(jumpy, acone)
    assert out.limit == "recording" and "10 mm" in out.lines[1] and out.lines[-1].startswith("fix: none on the robot's side")


def test_out_of_reach_names_the_arm_tick_and_error_and_the_placement_that_fixes_it(acone):
    reach, _ = sweep(acone, "left", "+x", step_m=0.01, max_m=1.2)
    ep = line(np.array([1.0, 0.0, 0.0]), reach + 0.12, 0.1)
    out = explain(ep, acone)
    home = score_episode(ep, acone, ReplayParams(keep_diagnostics=True))
    assert out.limit == "tracking" and out.scores["S"] == pytest.approx(home.S)
    m = re.search(r"(left|right) arm at t=([\d.]+)s \(tick (\d+)\) is (\d+) mm", out.lines[1])
    assert m, out.lines
    arm, tick, mm = m.group(1), int(m.group(3)), int(m.group(4))
    assert arm == home.max_track_arm
    assert mm == round(1000 * home.diagnostics[f"{arm}_pos_err_m"][tick])  # the replay's own number at that tick
    assert "out of reach" in out.lines[1]
    fix = out.fix["placement"]
    assert fix["S"] >= home.S + 30 and fix["offset_m"][0] < 0  # moved back towards the robot
    assert any(f"S {fix['S']:.1f}" in line_ for line_ in out.lines if line_.startswith("fix:"))


def test_a_motion_only_too_fast_gets_the_slow_down_that_fixes_it():
    emb = robots.load("rm75")
    ep, _ = joint_space_motion(emb, 3, amplitude_rad=0.7)
    out = explain(faster(ep, 3.0), emb)
    assert out.limit == "tracking", out.lines
    slow = out.fix["slow_down"]
    assert 1.0 < slow["factor"] <= 3.0 and slow["S"] > out.scores["S"] + 2, out.lines
    assert any(f"{slow['factor']:.2f}x slower" in s for s in out.lines)


def test_the_cli_explains_a_real_trajectory_and_refuses_an_ambiguous_folder_in_one_line(tmp_path):
    from test_formats_conformance import frames, orbslam3_csv

    from vista_core.video import write_video

    rows = np.loadtxt(Path(__file__).parent / "data" / "orbslam3_camera_trajectory_rgbd.txt")
    for name in ("demo_C0001_2024.10.05_08.00.00.000000", "demo_C0001_2024.10.05_08.05.00.000000"):
        demo = tmp_path / "demos" / name
        orbslam3_csv(demo / "camera_trajectory.csv", rows[:, 0], rows[:, 1:4], rows[:, 4:8], fps=30.0)
        write_video(demo / "raw_video.mp4", frames(len(rows)), 30)
    vista = [sys.executable, "-m", "vista_cli.main", "why", str(tmp_path)]
    many = subprocess.run(vista + ["--embodiment", "rm75"], capture_output=True, text=True, timeout=300)
    assert many.returncode == 2 and many.stderr.count("\n") == 1 and "--episode" in many.stderr, many.stderr
    one = subprocess.run(vista + ["--embodiment", "rm75", "--episode",
                                  "demos/demo_C0001_2024.10.05_08.00.00.000000/camera_trajectory.csv", "--no-fixes"],
                         capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr
    lines = one.stdout.splitlines()
    assert lines[0].startswith("demos/demo_C0001_2024.10.05_08.00.00.000000/camera_trajectory.csv on rm75 at home: S ")
    assert lines[1].startswith("limited by tracking: right arm at t=") and "out of reach" in lines[1], lines
    assert "Traceback" not in one.stderr and "ERROR" not in one.stderr
