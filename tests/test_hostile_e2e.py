"""Hostile input through the whole pipeline (slow: real Prefect flows on a local Ray).

- A folder holding every hostile case beside good episodes of every format goes through ingest
  and export: each bad one has its reason, every good one is in the LeRobot export, and an episode
  deleted between ingest and export is skipped with its reason while the rest are exported.
- Two ingests into one catalog at once write each replay once; a truncated part is quarantined and
  what it held is scored again by the next ingest.
- After SIGKILL of ``vista ingest`` no process of that run remains 5 s later.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import zarr

from vista_cli import reaper
from vista_core.catalog.store import Catalog
from vista_core.synth.generate import SynthConfig, arms_for, synth_episode, write_episodes

pytestmark = pytest.mark.slow
VISTA = str(Path(sys.executable).parent / "vista")
CFG = SynthConfig(image_size=16, n_waypoints=1, fps=30.0)
GOOD_WRITERS = ("fastumi_hdf5", "fastumi_hdf5_hands", "fastumi_session", "slam_csv", "umi_zarr", "lerobot_v21", "lerobot_v30",
                "lerobot_umi")


def vista(*args, timeout=900):
    proc = subprocess.run([VISTA, *map(str, args)], capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout[proc.stdout.index("{"):]) if "--json" in args else proc


def hostile_folder(root: Path) -> tuple[set[str], dict[str, str]]:
    """Good episodes of every format beside every hostile case; returns (good ids, bad id -> code)."""
    good: set[str] = set()
    bad: dict[str, str] = {}
    s = 500
    for w in GOOD_WRITERS:
        s += 1
        cfg = SynthConfig(**{**CFG.__dict__, "arms": arms_for(w, True)})
        path = write_episodes([synth_episode(s, cfg)], w, root / "good" / w, "ep", fps=30)
        rel = path.relative_to(root).as_posix()
        good.add(rel + ("#0000" if w == "umi_zarr" else "#000000" if w.startswith("lerobot") else ""))
    hostile = root / "hostile"
    # FastUMI sessions whose clamp file is empty / header-only
    for name, content in (("empty_clamp", ""), ("header_clamp", "# t width\n")):
        p = write_episodes([synth_episode(s := s + 1, CFG)], "fastumi_session", hostile, name, fps=30)
        (p / "left_hand/Clamp_Data/clamp_data_tum.txt").write_text(content)
        bad[p.relative_to(root).as_posix()] = "missing_stream"
    # an HDF5 of a few KB declaring ten million samples
    with h5py.File(hostile / "huge.hdf5", "w") as f:
        f.create_dataset("observations/qpos", shape=(10_000_000, 8), dtype="f8", chunks=(4096, 8))
    bad["hostile/huge.hdf5"] = "unreadable_file"
    # a UMI zarr with decreasing episode_ends
    z = write_episodes([synth_episode(s := s + 1, CFG), synth_episode(s := s + 1, CFG)], "umi_zarr", hostile, "bad_ends", fps=30)
    store = zarr.ZipStore(str(z), mode="a")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        zarr.open_group(store)["meta/episode_ends"][:] = np.array([90, 20])
    store.close()
    bad["hostile/bad_ends.zarr.zip"] = "unreadable_file"
    # LeRobot with fps 0
    lr = write_episodes([synth_episode(s := s + 1, CFG)], "lerobot_v21", hostile, "fps_zero", fps=30)
    info = json.loads((lr / "meta/info.json").read_text())
    info["fps"] = 0
    (lr / "meta/info.json").write_text(json.dumps(info))
    bad["hostile/fps_zero"] = "unreadable_file"
    # a zero-byte SLAM csv, and a UMI demo SLAM did not localise
    (hostile / "demos/demo_empty").mkdir(parents=True)
    (hostile / "demos/demo_empty/camera_trajectory.csv").write_bytes(b"")
    bad["hostile/demos/demo_empty/camera_trajectory.csv"] = "unreadable_file"
    one = synth_episode(s := s + 1, SynthConfig(**{**CFG.__dict__, "arms": ("right",)}))
    lost = write_episodes([one], "slam_csv", hostile / "demos", "demo_lost", fps=30).parent
    (lost / "camera_trajectory.csv").unlink()
    bad["hostile/demos/demo_lost"] = "missing_stream"
    # a truncated HDF5, random bytes, a name with a newline, a file nothing reads
    t = write_episodes([synth_episode(s := s + 1, CFG)], "fastumi_hdf5", hostile, "truncated", fps=30)
    t.write_bytes(t.read_bytes()[: t.stat().st_size // 2])
    bad["hostile/truncated.hdf5"] = "unreadable_file"
    (hostile / "noise.hdf5").write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    bad["hostile/noise.hdf5"] = "unreadable_file"
    nl = write_episodes([synth_episode(s := s + 1, CFG)], "fastumi_hdf5", root / "good", "line\nbreak", fps=30)
    good.add(nl.relative_to(root).as_posix())
    # a name that is not UTF-8 (a Linux name is bytes): recorded under a printable id, and still exported
    raw = write_episodes([synth_episode(s := s + 1, CFG)], "fastumi_hdf5", root / "good", "tmp-bytes", fps=30)
    os.rename(raw, os.fsdecode(os.fsencode(raw.parent) + b"/ep\xff-latin1.hdf5"))
    good.add("good/ep\\xff-latin1.hdf5")
    # a FIFO and a device named like episodes: reported, never opened
    os.mkfifo(hostile / "fifo.hdf5")
    (hostile / "zero.hdf5").symlink_to("/dev/zero")
    bad["hostile/fifo.hdf5"] = bad["hostile/zero.hdf5"] = "unreadable_file"
    (hostile / "README.txt").write_text("not an episode")
    return good, bad


def test_hostile_folder_through_ingest_and_export(tmp_path, ray_cluster):
    root = tmp_path / "raw"
    good, bad = hostile_folder(root)
    cat = tmp_path / "cat"
    stats = vista("ingest", root, "--catalog", cat, "--embodiment", "rm75", "--batch-size", "4", "--ray-address", ray_cluster, "--json")
    eps = {r["episode_id"]: r for r in Catalog(cat).read("episodes").to_pylist()}
    assert set(eps) == good | set(bad), set(eps) ^ (good | set(bad))
    for eid, code in bad.items():
        assert not eps[eid]["precheck_passed"] and eps[eid]["reasons"] == [code], (eid, eps[eid]["details"])
    for eid in good:
        assert eps[eid]["precheck_passed"], (eid, eps[eid]["details"])
    assert stats["replays"] == len(good)
    scores = Catalog(cat).read("scores").to_pylist()
    assert all(r["error"] is None and r["S"] is not None for r in scores)
    # one good episode disappears between ingest and export, another is replaced by a different
    # recording: each is skipped with its reason (never exported under the old score), the rest exported
    gone = root / "good/fastumi_hdf5/ep.hdf5"
    gone.unlink()
    changed = root / "good/fastumi_hdf5_hands/ep.hdf5"
    write_episodes([synth_episode(999, SynthConfig(**{**CFG.__dict__, "arms": arms_for("fastumi_hdf5_hands", True)}))],
                   "fastumi_hdf5_hands", tmp_path / "other", "ep", fps=30).replace(changed)
    out = vista("export", cat, "--out", tmp_path / "export", "--threshold", "0", "--json")
    assert out["selected"] == len(good) and out["exported"] == len(good) - 2, out
    assert sorted(out["skipped"]) == ["good/fastumi_hdf5/ep.hdf5", "good/fastumi_hdf5_hands/ep.hdf5"], out["skipped"]
    assert "unreadable_file" in out["skipped"]["good/fastumi_hdf5/ep.hdf5"]
    assert "source_changed" in out["skipped"]["good/fastumi_hdf5_hands/ep.hdf5"], out["skipped"]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    # one LeRobot dataset per arm layout: the dual-arm majority, and the single-arm SLAM episode beside it
    # (SLAM csv carries no gripper: a pose-only dataset)
    assert set(out["datasets"]) == {"left+right", "right+pose-only"} and out["dataset"] == out["datasets"]["left+right"]
    n = {arms: LeRobotDataset("vista/export", root=p).num_episodes for arms, p in out["datasets"].items()}
    assert n == {"left+right": len(good) - 3, "right+pose-only": 1}
    assert Path(out["datasets"]["right+pose-only"]).name == "export-right-pose-only"
    sel = json.loads((Path(out["dataset"]) / "meta/vista_selection.json").read_text())
    single = json.loads((Path(out["datasets"]["right+pose-only"]) / "meta/vista_selection.json").read_text())
    assert set(sel["exported"]) | set(single["exported"]) == good - {"good/fastumi_hdf5/ep.hdf5", "good/fastumi_hdf5_hands/ep.hdf5"}
    assert {s["episode_id"] for s in sel["skipped"]} == {"good/fastumi_hdf5/ep.hdf5", "good/fastumi_hdf5_hands/ep.hdf5"}
    text = vista("catalog", "query", cat, "SELECT episode_id FROM episodes WHERE episode_id LIKE 'good/line%'").stdout
    assert text.splitlines() == ["episode_id", "good/line\\nbreak.hdf5"]  # one record, one line


def test_two_ingests_at_once_write_each_replay_once_and_a_bad_part_heals(tmp_path, ray_cluster):
    root = tmp_path / "raw"
    for k in range(3):
        write_episodes([synth_episode(700 + k, CFG)], "fastumi_hdf5", root, f"ep{k}", fps=30)
    cat = tmp_path / "cat"
    env = {**os.environ}
    cmd = [VISTA, "ingest", str(root), "--catalog", str(cat), "--embodiment", "rm75,acone", "--ray-address", ray_cluster, "--json"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    stats = [json.loads(o[0][o[0].index("{"):]) for o in outs]
    assert sorted(s["replays"] for s in stats) == [0, 6]
    files = sorted((cat / "scores").glob("part-*.parquet"))
    import pyarrow.parquet as pq

    assert sum(pq.read_metadata(f).num_rows for f in files) == 6  # 6 rows for 6 replays, not 12
    # truncate one score part: quarantined, and the next ingest scores what it held again
    victim = files[0]
    held = pq.read_metadata(victim).num_rows
    victim.write_bytes(victim.read_bytes()[:100])
    again = vista(*cmd[1:])
    assert again["replays"] == held
    assert Catalog(cat).read("scores").num_rows == 6 and len(Catalog(cat).quarantined()) == 1


def _token_of(cli_pid: int) -> str | None:
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            argv = Path(f"/proc/{name}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"vista_cli.reaper" in argv and argv[-2:-1] == [str(cli_pid).encode()]:
            return argv[-3].decode()
    return None


def test_sigkill_of_the_cli_leaves_no_process_of_its_run(tmp_path):
    root = tmp_path / "raw"
    for k in range(6):
        write_episodes([synth_episode(800 + k, CFG)], "fastumi_hdf5", root, f"ep{k}", fps=30)
    proc = subprocess.Popen([VISTA, "ingest", str(root), "--catalog", str(tmp_path / "cat"), "--embodiment", "rm75,acone,r1pro",
                             "--batch-size", "1", "--ray-num-cpus", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    token = None
    while time.monotonic() < deadline:
        token = token or _token_of(proc.pid)
        if token and len(reaper.marked(token, {proc.pid})) >= 3:  # the Prefect server and Ray's processes are up
            break
        assert proc.poll() is None, "the ingest ended before it could be killed"
        time.sleep(0.5)
    assert token, "no watcher found for the CLI"
    deadline = time.monotonic() + 60  # Ray's agents (whose environment reads as zeros: no token) are up
    while time.monotonic() < deadline and not any(b"Agent" in _cmdline(p) for p in reaper.descendants(proc.pid)):
        time.sleep(0.5)
    time.sleep(2 * reaper.POLL_S)  # recorded by the watcher
    before = reaper.marked(token, {proc.pid})
    assert len(before) >= 3, before
    tree = reaper.descendants(proc.pid)  # every process the run started, token or not
    assert any(b"Agent" in _cmdline(p) for p in tree), [_cmdline(p) for p in tree]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    time.sleep(5)
    left = reaper.marked(token, set())
    assert left == [], [_cmdline(p) for p in left]
    survivors = [p for p in reaper.alive(tree) if b"vista_cli.reaper" not in _cmdline(p)]
    assert survivors == [], [_cmdline(p) for p in survivors]


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()[:200]
    except OSError:
        return b""
