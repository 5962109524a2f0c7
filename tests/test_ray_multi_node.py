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
    assert "warm_workers" not in stats, stats  # a temporary API (new every run): plain Ray tasks, no pool
    rows = Catalog(cat).read("scores").to_pylist()
    assert len(rows) == 6 and {r["embodiment"] for r in rows} == {"rm75"}
    # the cluster outlives the run (it is the user's), and a re-run on it is idempotent
    assert len(_alive_nodes(cluster)) == 2
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    stats2 = json.loads(again.stdout[again.stdout.index("{"):])
    assert stats2["replays"] == 0 and stats2["skipped_already_scored"] == 6
    assert Catalog(cat).read("scores").num_rows == 6


def _driver(address: str, code: str) -> str:
    """Run ``code`` in a fresh Ray driver on the cluster; its printed output."""
    prog = f"import json, time, ray; ray.init(address={address!r}, log_to_driver=False, logging_level='ERROR')\n" + code
    out = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, timeout=300, cwd=REPO,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def _pool_names(address: str) -> list[str]:
    code = ("from flows.warm_pool import NAMESPACE\n"
            "print('NAMES ' + json.dumps(sorted(a['name'] for a in ray.util.list_named_actors(all_namespaces=True) "
            "if a['namespace'] == NAMESPACE)))")
    line = next(ln for ln in _driver(address, code).splitlines() if ln.startswith("NAMES "))
    return json.loads(line[6:])


@pytest.fixture(scope="module")
def prefect_api(tmp_path_factory):
    """A Prefect API server that outlives the runs (``prefect server start``), as a deployment has."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    from local_services import prefect_server

    env = {**os.environ, "PREFECT_HOME": str(tmp_path_factory.mktemp("prefect-server")),
           "PREFECT_SERVER_ANALYTICS_ENABLED": "false"}
    env.pop("PREFECT_API_URL", None)
    with prefect_server(env, cwd=REPO) as url:
        yield url


def test_multi_node_warm_workers_outlive_runs_and_a_lost_one_is_replaced(cluster, prefect_api, tmp_path):
    """With a running Prefect server the tasks run on warm workers (one per CPU of each node) that
    the next run reuses; one killed between runs is started again by the next run."""
    cfg = SynthConfig(image_size=16, n_waypoints=1)

    def ingest(name: str, seeds: range) -> dict:
        raw = tmp_path / f"raw-{name}"
        for k in seeds:
            write_episodes([synth_episode(k, cfg)], "fastumi_hdf5", raw, f"episode_{k}", fps=30.0)
        cmd = [str(BIN / "vista"), "ingest", str(raw), "--catalog", str(tmp_path / f"catalog-{name}"), "--embodiment",
               "rm75", "--batch-size", "1", "--ray-address", cluster, "--json"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path,
                              env={**os.environ, "PREFECT_API_URL": prefect_api})
        assert proc.returncode == 0, proc.stderr[-3000:]
        return json.loads(proc.stdout[proc.stdout.index("{"):])

    first = ingest("a", range(800, 804))
    warm = first["warm_workers"]
    assert first["replays"] == 4 and first["nodes_used"] == 2, first
    assert (warm["actors"], warm["reused"]) == (2, 0) and len(warm["pool"]) == 20, first  # started by this run
    names = [n for n in _pool_names(cluster) if n.startswith(warm["pool"] + "-")]
    assert len(names) == 2, names  # the pool outlives the run: one worker per node
    again = ingest("b", range(810, 814))
    assert again["replays"] == 4 and again["nodes_used"] == 2 and again["warm_workers"] == {**warm, "reused": 2}, again
    _driver(cluster, f"from flows.warm_pool import NAMESPACE\nray.kill(ray.get_actor({names[-1]!r}, namespace=NAMESPACE))")
    third = ingest("c", range(820, 824))
    assert third["replays"] == 4 and third["warm_workers"] == {**warm, "reused": 1}, third
    for name in "abc":
        assert Catalog(tmp_path / f"catalog-{name}").read("scores").num_rows == 4


def test_multi_node_a_task_whose_warm_worker_dies_runs_again_as_a_plain_task(cluster):
    code = ("import uuid\nfrom flows.warm_pool import WarmFuture\n"
            "@ray.remote(num_cpus=0)\n"
            "class Slow:\n"
            "    def nap(self):\n"
            "        time.sleep(60)\n"
            "a = Slow.remote()\n"
            "ref = a.nap.remote()\n"
            "time.sleep(2.0)\n"
            "ray.kill(a)\n"
            "answer = ray.remote(num_cpus=0)(lambda: 42)\n"
            "print('GOT', WarmFuture(uuid.uuid4(), lambda: answer.remote(), ref).result())\n")
    assert "GOT 42" in _driver(cluster, code)


def test_multi_node_an_idle_warm_worker_ends_itself(cluster):
    code = ("from flows.warm_pool import NAMESPACE, WarmWorker\n"
            "a = WarmWorker.options(name='idle-probe', namespace=NAMESPACE, lifetime='detached').remote(1.0)\n"
            "ray.get(a.touch.remote())\n"
            "names = lambda: [x['name'] for x in ray.util.list_named_actors(all_namespaces=True)]\n"
            "print('BEFORE', 'idle-probe' in names())\n"
            "deadline = time.time() + 30\n"
            "while 'idle-probe' in names() and time.time() < deadline:\n"
            "    time.sleep(0.5)\n"
            "print('AFTER', 'idle-probe' in names(), round(time.time() - deadline + 30, 1))\n")
    out = _driver(cluster, code)
    assert "BEFORE True" in out and "AFTER False" in out, out
