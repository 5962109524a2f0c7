"""Fault injection on the ingest flow: a Ray worker killed by PID mid-run, and a whole run killed
and restarted. Neither loses nor duplicates an episode; the catalog equals an uninterrupted run's."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from vista_core.catalog.store import Catalog
from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

pytestmark = pytest.mark.slow
VISTA = str(Path(sys.executable).parent / "vista")
EMBS = "rm75,acone"
N = 6


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    root = tmp_path_factory.mktemp("raw")
    cfg = SynthConfig(image_size=16, n_waypoints=2)
    for k in range(N):
        write_episodes([synth_episode(500 + k, cfg)], "fastumi_hdf5", root, f"episode_{k}", fps=30.0)
    return root


def ingest_cmd(raw, catalog, ray_address):
    """One ``vista ingest`` on the session's Ray cluster: killing its driver or a worker leaves the
    cluster up, as on a user's cluster."""
    return [VISTA, "ingest", str(raw), "--catalog", str(catalog), "--embodiment", EMBS, "--batch-size", "1",
            "--ray-address", ray_address, "--json"]


def run_ingest(raw, catalog, ray_address):
    proc = subprocess.run(ingest_cmd(raw, catalog, ray_address), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout[proc.stdout.index("{"):])


@pytest.fixture(scope="module")
def reference(raw, tmp_path_factory, ray_cluster):
    cat = tmp_path_factory.mktemp("ref") / "catalog"
    run_ingest(raw, cat, ray_cluster)
    return scores_of(Catalog(cat))


def scores_of(cat: Catalog) -> dict:
    return {(r["episode_id"], r["embodiment"]): (r["S"], r["s_ef"], r["s_sr"]) for r in cat.read("scores").to_pylist()}


def raw_score_rows(cat: Catalog) -> int:
    import pyarrow.parquet as pq

    return sum(pq.read_metadata(p).num_rows for p in cat.parts("scores"))


def assert_matches_reference(cat: Catalog, reference: dict) -> None:
    got = scores_of(cat)
    assert got.keys() == reference.keys() and len(got) == N * 2
    for k, v in reference.items():
        assert got[k] == pytest.approx(v, abs=1e-9), k
    assert raw_score_rows(cat) == len(got)  # nothing written twice
    assert not [p for p in (cat.root / "scores").iterdir() if p.name.startswith(".")]  # no half-written part visible


def test_killed_ray_worker_loses_nothing(raw, reference, tmp_path, ray_cluster):
    cat_dir = tmp_path / "catalog"
    proc = subprocess.Popen(ingest_cmd(raw, cat_dir, ray_cluster), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    killed = None
    deadline = time.time() + 300
    while killed is None and time.time() < deadline and proc.poll() is None:
        for p in psutil.process_iter(["pid", "cmdline", "name"]):
            title = " ".join(p.info["cmdline"] or []) + " " + (p.info["name"] or "")
            if "ray::validate-batch" in title:
                os.kill(p.info["pid"], signal.SIGKILL)
                killed = p.info["pid"]
                break
        time.sleep(0.05)
    out, err = proc.communicate(timeout=900)
    assert killed is not None, "no scoring worker was seen running"
    assert proc.returncode == 0, err[-3000:]
    assert_matches_reference(Catalog(cat_dir), reference)


def test_killed_run_resumes_to_the_same_catalog(raw, reference, tmp_path, ray_cluster):
    cat_dir = tmp_path / "catalog"
    proc = subprocess.Popen(ingest_cmd(raw, cat_dir, ray_cluster), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if (cat_dir / "scores").exists() and len(list((cat_dir / "scores").glob("part-*.parquet"))) >= 2:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the flow process and its Ray workers, mid-run
    proc.wait(60)
    # a Ray worker that was mid-task when its driver died may still finish and write its part
    # (workers write their own parts); wait until the catalog stops changing before counting
    parts, stable_since = None, time.time()
    while time.time() - stable_since < 5 and time.time() < deadline + 60:
        now = sorted(p.name for p in (cat_dir / "scores").glob("part-*.parquet"))
        if now != parts:
            parts, stable_since = now, time.time()
        time.sleep(0.2)
    done_before = len(scores_of(Catalog(cat_dir)))
    assert 0 < done_before < N * 2, done_before
    again = run_ingest(raw, cat_dir, ray_cluster)
    assert again["replays"] == N * 2 - done_before  # only what the killed run had not finished
    assert_matches_reference(Catalog(cat_dir), reference)
