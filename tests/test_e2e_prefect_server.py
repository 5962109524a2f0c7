"""End to end: a real Prefect server (SQLite, temporary PREFECT_HOME, free loopback port), the
deployments served by `vista serve`, runs triggered through the REST API as the UI does."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from deployments.serve import build_deployments
from vista_core.catalog.query import query
from vista_core.catalog.store import Catalog
from vista_core.synth.generate import SynthConfig, inject, synth_episode, write_episodes

pytestmark = pytest.mark.slow
BIN = Path(sys.executable).parent
SERVED = len(build_deployments("/src", "/catalog"))  # what `vista serve` registers


def wait_for(predicate, timeout: float, what: str, proc=None):
    end = time.time() + timeout
    while time.time() < end:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"{what}: process exited with {proc.returncode}")
        try:
            value = predicate()
            if value:
                return value
        except httpx.HTTPError:
            pass
        time.sleep(1.0)
    raise AssertionError(f"timed out waiting for {what}")


def stop(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def stack(tmp_path_factory, free_port):
    root = tmp_path_factory.mktemp("e2e")
    raw = root / "raw"
    cfg = SynthConfig(image_size=16, n_waypoints=1)
    for k in range(2):
        write_episodes([synth_episode(400 + k, cfg)], "fastumi_hdf5", raw, f"episode_{k}", fps=30.0)
    write_episodes([inject(synth_episode(499, cfg), "non_finite", "fastumi_hdf5")], "fastumi_hdf5", raw, "episode_bad", fps=30.0)
    port = free_port()
    api = f"http://127.0.0.1:{port}/api"
    env = {**os.environ, "PREFECT_HOME": str(root / "prefect"), "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
           "PREFECT_API_DATABASE_CONNECTION_URL": f"sqlite+aiosqlite:///{root / 'prefect.db'}", "PREFECT_UI_ENABLED": "false",
           "PREFECT_LOGGING_LEVEL": "WARNING"}
    server = subprocess.Popen([str(BIN / "prefect"), "server", "start", "--host", "127.0.0.1", "--port", str(port)], env=env,
                              stdout=open(root / "server.log", "w"), stderr=subprocess.STDOUT, start_new_session=True)
    serve = None
    try:
        wait_for(lambda: httpx.get(f"{api}/health", timeout=5).status_code == 200, 180, "the Prefect server", server)
        env_client = {**env, "PREFECT_API_URL": api}
        serve = subprocess.Popen([str(BIN / "vista"), "serve", "--source", str(raw), "--catalog", str(root / "catalog"),
                                  "--embodiment", "rm75", "--no-schedule"], env=env_client,
                                 stdout=open(root / "serve.log", "w"), stderr=subprocess.STDOUT, start_new_session=True)

        def deployments():
            r = httpx.post(f"{api}/deployments/filter", json={}, timeout=10)
            names = {(d["name"], d["flow_id"]): d["id"] for d in r.json()}
            return names if len(names) >= SERVED else None

        wait_for(deployments, 180, "the served deployments", serve)
        yield {"api": api, "root": root, "raw": raw, "catalog": root / "catalog", "env": env_client, "server": server,
               "serve": serve}
    finally:
        if serve is not None:
            stop(serve)
        stop(server)


def deployment_id(api: str, flow: str, name: str) -> str:
    r = httpx.get(f"{api}/deployments/name/{flow}/{name}", timeout=10)
    r.raise_for_status()
    return r.json()["id"]


def run_and_wait(api: str, flow: str, name: str, parameters: dict, timeout: float = 600) -> dict:
    dep = deployment_id(api, flow, name)
    for attempt in range(30):  # a busy SQLite server answers 503 for a moment: retry, as Prefect's own client does
        r = httpx.post(f"{api}/deployments/{dep}/create_flow_run", json={"parameters": parameters}, timeout=30)
        if r.status_code != 503:
            break
        time.sleep(2.0)
    r.raise_for_status()
    run_id = r.json()["id"]

    def finished():
        fr = httpx.get(f"{api}/flow_runs/{run_id}", timeout=10).json()
        return fr if fr["state"]["type"] in ("COMPLETED", "FAILED", "CRASHED", "CANCELLED") else None

    fr = wait_for(finished, timeout, f"flow run {flow}/{name}")
    assert fr["state"]["type"] == "COMPLETED", fr["state"]
    return fr


def test_ui_triggered_runs_through_the_prefect_api(stack, ray_cluster):
    api, cat_dir = stack["api"], stack["catalog"]
    params = {"source": str(stack["raw"]), "catalog": str(cat_dir), "embodiments": ["rm75", "acone"],
              "compute": {"batch_size": 2, "ray_address": ray_cluster}}
    fr = run_and_wait(api, "ingest_and_validate", "nightly", params)
    # one flow run per ingest, no inner subflow: the batches are its own task runs (3 episodes, batch size
    # 2, but at least ~8 tasks asked for so few: one episode a task, 3 tasks)
    children = httpx.post(f"{api}/flow_runs/filter", json={"flow_runs": {"parent_flow_run_id": {"any_": [fr["id"]]}}},
                          timeout=10).json()
    assert children == []
    task_runs = httpx.post(f"{api}/task_runs/filter", json={"flow_runs": {"id": {"any_": [fr["id"]]}}}, timeout=10).json()
    batches = [t for t in task_runs if t["task_key"].startswith("validate_batch") or t["name"].startswith("validate-batch")]
    assert len(batches) == 3 and all(t["state"]["type"] == "COMPLETED" for t in batches), task_runs
    cat = Catalog(cat_dir)
    eps = {r["episode_id"]: r for r in cat.read("episodes").to_pylist()}
    assert len(eps) == 3 and eps["episode_bad.hdf5"]["reasons"] == ["non_finite"]
    scores = cat.read("scores").to_pylist()
    assert {(r["episode_id"], r["embodiment"]) for r in scores} == {(f"episode_{k}.hdf5", e) for k in range(2) for e in ("rm75", "acone")}
    # a re-run replays nothing: checked once, end to end, in tests/test_flows_ingest.py

    weights = {"catalog": str(cat_dir), "weights": {"continuity": 0.5, "self_collision": 2.0, "fidelity": 0.5}}
    run_and_wait(api, "rescore", "on-demand", weights)
    rows = query(cat, "SELECT weights, s_tc, s_sr, s_ef, S FROM scores").to_pylist()
    new = [r for r in rows if r["weights"] == [0.5, 2.0, 0.5]]
    assert len(new) == 4 and len(rows) == 8
    for r in new:
        assert r["S"] == pytest.approx(100 * (r["s_tc"] / 100) ** 0.5 * (r["s_sr"] / 100) ** 2 * (r["s_ef"] / 100) ** 0.5, abs=1e-9)


def test_prefect_cli_deployment_run_with_one_parameter(stack):
    """What the README tells a user: `prefect deployment run ingest_and_validate/nightly --param source=DIR`;
    the run they started carries the summary artifact and the report link."""
    api, raw = stack["api"], stack["root"] / "raw-cli"
    cfg = SynthConfig(image_size=16, n_waypoints=1)
    write_episodes([synth_episode(450, cfg)], "fastumi_hdf5", raw, "episode_cli", fps=30.0)
    cat_dir = stack["root"] / "catalog-cli"
    proc = subprocess.run([str(BIN / "prefect"), "deployment", "run", "ingest_and_validate/nightly", "--param", f"source={raw}",
                           "--param", f"catalog={cat_dir}", "--watch", "--watch-timeout", "600"],
                          env=stack["env"], capture_output=True, text=True, timeout=700)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    runs = httpx.post(f"{api}/flow_runs/filter", json={"deployments": {"id": {"any_": [deployment_id(api, "ingest_and_validate", "nightly")]}},
                                                       "sort": "EXPECTED_START_TIME_DESC", "limit": 1}, timeout=10).json()
    run = runs[0]
    assert run["parameters"]["source"] == str(raw) and run["state"]["type"] == "COMPLETED"
    assert [r["episode_id"] for r in Catalog(cat_dir).read("scores").to_pylist()] == ["episode_cli.hdf5"]  # rm75: the served default
    arts = httpx.post(f"{api}/artifacts/filter", json={"artifacts": {"flow_run_id": {"any_": [run["id"]]}}}, timeout=10).json()
    by_key = {a["key"]: a for a in arts}
    assert "vista-validation-summary" in by_key and "1 episodes" in by_key["vista-validation-summary"]["data"]
    import re

    link = re.search(r"\]\((file://[^)]+)\)", by_key["vista-validation-report"]["data"]).group(1)  # Prefect stores links as markdown
    assert Path(link[len("file://"):]).is_file() and link in by_key["vista-validation-summary"]["data"]


@pytest.mark.serial  # times the command's stop (about 3.2 s here; 5.5 s once in the parallel phase at load 73)
def test_vista_serve_stops_within_5_s_of_sigterm_after_its_server_stopped_first(stack):
    """The server goes first (the serve's runner then retries a server that is gone); SIGTERM still
    ends `vista serve` within 5 s, saying so. Runs after the tests that use the stack (in one
    process), or alone with its own stack (scripts/run-tests' serial phase)."""
    server, serve = stack["server"], stack["serve"]
    os.killpg(server.pid, signal.SIGTERM)
    server.wait(60)
    time.sleep(5.0)  # the runner notices the server is gone and starts retrying
    assert serve.poll() is None, "vista serve ended by itself when its server stopped"
    t = time.monotonic()
    os.killpg(serve.pid, signal.SIGTERM)
    try:
        serve.wait(10)
    except subprocess.TimeoutExpired:
        pass
    took = time.monotonic() - t
    assert serve.poll() is not None and took <= 5.0, f"still running {took:.1f} s after SIGTERM"
    assert serve.returncode == 0 and "vista: serve stopped" in (stack["root"] / "serve.log").read_text()


def test_vista_server_start_serves_a_ui_that_calls_its_own_api(tmp_path, free_port):
    """`vista server start --port P` (not Prefect's default 4200): the UI's settings name P's API."""
    port = free_port()
    env = {**os.environ, "PREFECT_HOME": str(tmp_path / "prefect"),
           "PREFECT_API_DATABASE_CONNECTION_URL": f"sqlite+aiosqlite:///{tmp_path / 'prefect.db'}"}
    env.pop("PREFECT_UI_API_URL", None)
    proc = subprocess.Popen([str(BIN / "vista"), "server", "start", "--port", str(port)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        base = f"http://127.0.0.1:{port}"
        wait_for(lambda: httpx.get(f"{base}/api/health", timeout=5).status_code == 200, 180, "vista server start", proc)
        settings = httpx.get(f"{base}/ui-settings", timeout=10).json()
        assert settings["api_url"] == f"{base}/api"
        busy = subprocess.run([str(BIN / "vista"), "server", "start", "--port", str(port)], env=env, capture_output=True,
                              text=True, timeout=60)
        assert busy.returncode == 2 and f"port {port} is in use" in busy.stderr
        # a flow command pointed at no server says so at once, in one line
        dead = subprocess.run([str(BIN / "vista"), "rescore", str(tmp_path / "nocat"), "--weights", "1,1,1"],
                              env={**env, "PREFECT_API_URL": f"http://127.0.0.1:{free_port()}/api"}, capture_output=True,
                              text=True, timeout=120)
        assert dead.returncode == 2 and len(dead.stderr.strip().splitlines()) == 1, dead.stderr
    finally:
        stop(proc)
