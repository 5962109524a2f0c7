"""A real two-node Ray cluster on this machine: ``ray start --head`` and ``ray start --address``,
each node with its own CPU and temp folder, and ``vista ingest --ray-address`` scoring on both
(slow: it starts a cluster, a Prefect server and replays)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest

from vista_cli import reaper
from vista_core.catalog.store import Catalog
from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

pytestmark = pytest.mark.slow
BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def _ray(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "ray"), "start", *args, "--disable-usage-stats"], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def cluster(free_port):
    """Two nodes of one CPU each. Every process of the cluster carries this fixture's token in its
    environment, so it is ended exactly (``vista_cli.reaper.sweep``) without ``ray stop``, which
    would end every Ray on the machine."""
    token = uuid.uuid4().hex
    # short folders: Ray's unix sockets live under the temp folder (path limit ~107 bytes)
    tmp = [Path(tempfile.mkdtemp(prefix="vray", dir="/tmp")) for _ in range(2)]
    env = {**os.environ, reaper.TOKEN_ENV: token, "PYTHONPATH": str(REPO), "RAY_USAGE_STATS_ENABLED": "0",
           "RAY_prestart_worker_first_driver": "0"}  # as the README's commands
    env.pop("RAY_ADDRESS", None)
    port = free_port()
    try:
        head = _ray(env, "--head", f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=1", "--num-gpus=0",
                    f"--temp-dir={tmp[0]}", "--include-dashboard=false")
        assert head.returncode == 0, head.stdout[-2000:] + head.stderr[-2000:]
        address = f"127.0.0.1:{port}"
        worker = _ray(env, f"--address={address}", "--node-ip-address=127.0.0.1", "--num-cpus=1", "--num-gpus=0",
                      f"--temp-dir={tmp[1]}")
        assert worker.returncode == 0, worker.stdout[-2000:] + worker.stderr[-2000:]
        yield address
    finally:
        reaper.sweep(token, {os.getpid()}, grace_s=5.0)
        for t in tmp:
            shutil.rmtree(t, ignore_errors=True)


def _alive_nodes(address: str) -> list[dict]:
    code = ("import json, ray; ray.init(address=%r, log_to_driver=False); "
            "print('NODES ' + json.dumps([{'id': n['NodeID'], 'cpus': n['Resources'].get('CPU', 0)} "
            "for n in ray.nodes() if n['Alive']]))") % address
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180)
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("NODES "))
    return json.loads(line[6:])


def test_multi_node_ingest_runs_scoring_tasks_on_both_nodes(cluster, tmp_path):
    deadline = time.time() + 60
    while len(nodes := _alive_nodes(cluster)) < 2 and time.time() < deadline:
        time.sleep(1.0)
    assert len(nodes) == 2 and all(n["cpus"] == 1 for n in nodes), nodes
    raw = tmp_path / "raw"
    cfg = SynthConfig(image_size=16, n_waypoints=1)
    for k in range(6):
        write_episodes([synth_episode(700 + k, cfg)], "fastumi_hdf5", raw, f"episode_{k}", fps=30.0)
    cat = tmp_path / "catalog"
    cmd = [str(BIN / "vista"), "ingest", str(raw), "--catalog", str(cat), "--embodiment", "rm75", "--batch-size", "1",
           "--ray-address", cluster, "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    stats = json.loads(proc.stdout[proc.stdout.index("{"):])
    assert stats["tasks"] == 6 and stats["replays"] == 6 and stats["precheck_failed"] == 0
    assert stats["nodes_used"] == 2, stats  # one CPU per node and six one-episode tasks: both nodes score
    rows = Catalog(cat).read("scores").to_pylist()
    assert len(rows) == 6 and {r["embodiment"] for r in rows} == {"rm75"}
    # the cluster outlives the run (it is the user's); a re-run replays nothing (tests/test_flows_ingest.py)
    assert len(_alive_nodes(cluster)) == 2
