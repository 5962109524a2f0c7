"""`vista score` and `vista plot-replay` through the console script."""

import json
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from test_robot_models import UR_MJCF, UR_YAML  # noqa: E402  (tests/ is on sys.path under pytest)

VISTA = str(Path(sys.executable).parent / "vista")
KEYS = {"episode_id", "embodiment", "precheck_passed", "reasons", "s_tc", "s_sr", "s_ef", "S", "max_step_pos_m",
        "max_step_rot_deg", "min_collision_dist_m", "min_collision_pair", "max_track_pos_err_m", "max_track_rot_err_deg",
        "control_hz", "n_ticks"}


def run(*args):
    return subprocess.run([VISTA, *map(str, args)], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    root = tmp_path_factory.mktemp("score")
    assert run("synth", root, "--format", "fastumi_hdf5", "--episodes", "1", "--size", "16", "--waypoints", "1").returncode == 0
    assert run("synth", root, "--format", "fastumi_hdf5", "--episodes", "1", "--size", "16", "--fault", "time_gap", "--name", "gap").returncode == 0
    return root


def test_score_json_and_diagnostics(source, tmp_path):
    diag = tmp_path / "diag"
    proc = run("score", source, "--embodiment", "rm75,r1pro", "--json", "--diagnostics", diag, "--weights", "1,1.5,0.5")
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    assert len(rows) == 4 and all(KEYS <= set(r) for r in rows)
    bad = [r for r in rows if r["episode_id"] == "gap_0.hdf5"]
    assert [r["precheck_passed"] for r in bad] == [False, False] and all(r["S"] is None for r in bad)
    assert bad[0]["reasons"] == ["pose_gap"]
    assert bad[0]["details"][0].startswith("pose_gap: ") and len(bad[0]["details"][0]) > len("pose_gap: ")  # what and where
    assert all(r["details"] == [] for r in rows if r["precheck_passed"])
    good = [r for r in rows if r["precheck_passed"]]
    assert {r["embodiment"] for r in good} == {"rm75", "r1pro"}
    for r in good:
        assert r["control_hz"] == 50.0 and r["n_ticks"] > 50 and 0 <= r["S"] <= 100
        expected = 100 * (r["s_tc"] / 100) ** 1 * (r["s_sr"] / 100) ** 1.5 * (r["s_ef"] / 100) ** 0.5
        assert r["S"] == pytest.approx(expected)
        assert r["S_cross"] == pytest.approx(sum(g["S"] for g in good) / 2)
        table = pq.read_table(r["diagnostics"])
        assert table.num_rows == r["n_ticks"]
        assert {"t_s", "right_desired_x", "right_reached_x", "right_pos_err_m", "min_pair_distance_m", "min_pair",
                "pos_util_right_joint_1" if r["embodiment"] == "rm75" else "vel_util_right_arm_joint1"} <= set(table.column_names)
        assert r["sample_hz"] == pytest.approx(30.0)
        assert max(table.column("right_pos_err_m").to_pylist() + table.column("left_pos_err_m").to_pylist()) == pytest.approx(r["max_track_pos_err_m"])
    png = tmp_path / "plot.png"
    assert run("plot-replay", good[0]["diagnostics"], "--out", png).returncode == 0 and png.stat().st_size > 10_000


def test_score_on_a_user_robot_folder(source, tmp_path):
    folder = tmp_path / "my_ur5e"
    folder.mkdir()
    (folder / "arm.xml").write_text(UR_MJCF)
    (folder / "embodiment.yaml").write_text(UR_YAML)
    proc = run("score", source / "episode_0.hdf5", "--embodiment", folder, "--json")
    assert proc.returncode == 0, proc.stderr
    (row,) = json.loads(proc.stdout)
    assert row["embodiment"] == "ur5e_like" and row["precheck_passed"] and row["S"] is not None


def test_an_episode_not_scored_says_what_and_where(source):
    proc = run("score", source / "gap_0.hdf5", "--embodiment", "acone")
    assert proc.returncode == 0, proc.stderr
    (row,) = json.loads(run("score", source / "gap_0.hdf5", "--embodiment", "acone", "--json").stdout)
    assert len(row["details"]) == 2 and all(d.startswith("pose_gap: ") for d in row["details"])  # each arm's pose
    (line,) = proc.stdout.splitlines()
    assert line.split("not scored: ", 1)[1] == (
        f"{row['details'][0]} (+1 more: `vista precheck` lists them)"), proc.stdout


def test_score_usage_errors(source):
    assert run("score", source, "--embodiment", "nope").returncode == 2
    proc = run("score", source, "--embodiment", "rm75", "--weights", "1,1,2")
    assert proc.returncode == 2 and "sum to 3" in proc.stderr


def test_score_with_placement_search_and_retiming_and_a_stored_dataset_placement(source, tmp_path):
    """The placement and retiming options through the console script: S_placed >= S_home (home is a
    candidate), the placement inside its box, a retime factor in [1, 3] or null; `vista placement
    --save` writes a placement that `score --placement-file` replays as a fixed one."""
    proc = run("score", source / "episode_0.hdf5", "--embodiment", "acone", "--placement", "search", "--retime", "--json")
    assert proc.returncode == 0, proc.stderr
    (r,) = json.loads(proc.stdout)
    assert r["placement_mode"] == "search" and r["S_placed"] >= r["S_home"] - 1e-9
    assert len(r["placement_offset_m"]) == 3 and max(abs(x) for x in r["placement_offset_m"]) <= 0.25 + 1e-9
    assert abs(r["placement_yaw_deg"]) <= 60 + 1e-9
    assert r["retime_factor"] is None or 1.0 <= r["retime_factor"] <= 3.05
    saved = tmp_path / "placement.json"
    proc = run("placement", source / "episode_0.hdf5", "--embodiment", "acone", "--threshold", "0", "--save", saved, "--json")
    assert proc.returncode == 0, proc.stderr
    stored = json.loads(saved.read_text())
    proc = run("score", source / "episode_0.hdf5", "--embodiment", "acone", "--placement-file", saved, "--json")
    assert proc.returncode == 0, proc.stderr
    (f,) = json.loads(proc.stdout)
    assert f["placement_mode"] == "fixed" and f["placement_offset_m"] == pytest.approx(stored["offset_m"])


def test_a_closed_pipe_stays_quiet(source):
    """`vista precheck --json | head -c 10`: the reader closed the pipe; the answer's start arrives
    and nothing is said about it."""
    import shlex

    piped = subprocess.run(f"{shlex.quote(VISTA)} precheck {shlex.quote(str(source))} --json | head -c 10", shell=True,
                           capture_output=True, text=True, timeout=600)
    assert piped.stdout.startswith("[") and "Exception" not in piped.stderr and "Traceback" not in piped.stderr, piped.stderr
