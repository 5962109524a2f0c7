"""A real two-node Ray cluster on this machine (the session's: ``ray start --head`` and ``ray start
--address``, each node with its own CPU and temp folder) and ``vista ingest --ray-address`` scoring
on both (slow: replays on Ray)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vista_core.catalog.store import Catalog
from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

pytestmark = pytest.mark.slow
BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def _alive_nodes(address: str) -> list[dict]:
    code = ("import json, ray; ray.init(address=%r, log_to_driver=False); "
            "print('NODES ' + json.dumps([{'id': n['NodeID'], 'cpus': n['Resources'].get('CPU', 0)} "
            "for n in ray.nodes() if n['Alive']]))") % address
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180)
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("NODES "))
    return json.loads(line[6:])


def test_multi_node_ingest_runs_scoring_tasks_on_both_nodes(ray_cluster, tmp_path):
    # ray_cluster: the session's two nodes of one CPU each (tests/conftest.py)
    deadline = time.time() + 60
    while len(nodes := _alive_nodes(ray_cluster)) < 2 and time.time() < deadline:
        time.sleep(1.0)
    assert len(nodes) == 2 and all(n["cpus"] == 1 for n in nodes), nodes
    raw = tmp_path / "raw"
    cfg = SynthConfig(image_size=16, n_waypoints=1)
    for k in range(6):
        write_episodes([synth_episode(700 + k, cfg)], "fastumi_hdf5", raw, f"episode_{k}", fps=30.0)
    cat = tmp_path / "catalog"
    cmd = [str(BIN / "vista"), "ingest", str(raw), "--catalog", str(cat), "--embodiment", "rm75", "--batch-size", "1",
           "--ray-address", ray_cluster, "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    stats = json.loads(proc.stdout[proc.stdout.index("{"):])
    assert stats["tasks"] == 6 and stats["replays"] == 6 and stats["precheck_failed"] == 0
    assert stats["nodes_used"] == 2, stats  # one CPU per node and six one-episode tasks: both nodes score
    rows = Catalog(cat).read("scores").to_pylist()
    assert len(rows) == 6 and {r["embodiment"] for r in rows} == {"rm75"}
    # the cluster outlives the run (it is the user's); a re-run replays nothing (tests/test_flows_ingest.py)
    assert len(_alive_nodes(ray_cluster)) == 2
