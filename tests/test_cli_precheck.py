"""`vista precheck` end to end through the installed console script."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vista_core.synth.generate import SynthConfig, make_mixed_dataset

VISTA = str(Path(sys.executable).parent / "vista")
KEYS = {"episode_id", "source", "format", "arms", "n_samples", "duration_s", "passed", "reasons", "details"}


def run(*args, **kw):
    return subprocess.run([VISTA, *map(str, args)], capture_output=True, text=True, timeout=600, env={**os.environ}, **kw)


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    root = tmp_path_factory.mktemp("mixed")
    plan = make_mixed_dataset(root, seed=3, config=SynthConfig(image_size=32, n_waypoints=2))
    # a file of random bytes that claims to be an episode
    (root / "episode_9.hdf5").write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    return root, plan


def test_mixed_folder_gives_exactly_the_injected_failures(mixed):
    root, plan = mixed
    proc = run("precheck", root, "--json")
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    assert all(KEYS <= set(r) for r in rows)
    by_id = {r["episode_id"]: r for r in rows}
    assert len(by_id) == len(rows) == 31  # 30 generated + the random file
    assert by_id.pop("episode_9.hdf5")["reasons"] == ["unreadable_file"]
    assert set(by_id) == set(plan.expected)
    assert len(plan.expected) == 30 and sum(bool(v) for v in plan.expected.values()) == 10
    for eid, codes in plan.expected.items():
        assert by_id[eid]["reasons"] == codes, (eid, plan.faults.get(eid), by_id[eid]["details"])
        assert by_id[eid]["passed"] is (not codes)
    formats = {r["format"] for r in rows}
    assert formats == {"fastumi_hdf5", "fastumi_session", "slam_csv", "umi_zarr", "lerobot"}
    clean = [r for r in rows if r["passed"]]
    assert all(r["n_samples"] >= 10 and r["duration_s"] > 1 for r in clean)


def test_human_summary(mixed):
    root, _ = mixed
    proc = run("precheck", root)
    assert proc.returncode == 0
    assert "31 episodes: 20 passed, 11 failed" in proc.stdout
    assert "unreadable_file" in proc.stdout


def test_usage_errors_are_one_line(tmp_path):
    proc = run("precheck", tmp_path / "nope")
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "no such file" in proc.stderr
    proc = run("precheck", tmp_path, "--format", "bogus")
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "unknown format 'bogus'" in proc.stderr


def test_format_override_reads_an_oddly_named_file(tmp_path):
    proc = run("synth", tmp_path / "raw", "--format", "fastumi_hdf5", "--episodes", "1", "--size", "16", "--waypoints", "1")
    assert proc.returncode == 0, proc.stderr
    (h5,) = (tmp_path / "raw").glob("*.hdf5")
    odd = h5.rename(h5.with_suffix(".dat"))
    auto = run("precheck", odd, "--json")  # nothing detected by name: a usage error, not "0 episodes"
    assert auto.returncode == 2 and auto.stdout == "" and auto.stderr.strip().count("\n") == 0
    assert "no supported episode format" in auto.stderr and "--format" in auto.stderr and "fastumi_hdf5" in auto.stderr
    forced = json.loads(run("precheck", odd, "--format", "fastumi_hdf5", "--json").stdout)
    assert len(forced) == 1 and forced[0]["passed"], forced


def test_synth_fault_cli(tmp_path):
    proc = run("synth", tmp_path, "--format", "fastumi_session", "--episodes", "2", "--fault", "gripper_gap", "--size", "16")
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(run("precheck", tmp_path, "--json").stdout)
    assert [r["reasons"] for r in rows] == [["gripper_gap"], ["gripper_gap"]]
    bad = run("synth", tmp_path / "x", "--format", "umi_zarr", "--fault", "time_gap")
    assert bad.returncode == 2 and "cannot be represented" in bad.stderr
