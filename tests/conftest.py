"""Shared fixtures. Caches that libraries write under $HOME are pointed at a temporary folder."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

_CACHE = Path(tempfile.mkdtemp(prefix="vista-test-cache-"))
os.environ.setdefault("HF_HOME", str(_CACHE / "hf"))
os.environ.setdefault("HF_LEROBOT_HOME", str(_CACHE / "lerobot"))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("RAY_TMPDIR", str(_CACHE / "ray"))
if os.environ.get("PYTEST_XDIST_WORKER"):  # each parallel worker's local Rays in a folder of its own
    os.environ["RAY_TMPDIR"] = str(Path(os.environ["RAY_TMPDIR"]) / os.environ["PYTEST_XDIST_WORKER"])
os.environ.setdefault("MPLCONFIGDIR", str(_CACHE / "mpl"))
os.environ.setdefault("PREFECT_HOME", str(_CACHE / "prefect"))
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")  # a loaded 2-core machine
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
# Ray (>= 2.5x) authenticates every connection with a token, which a bare ray.init() otherwise
# writes to ~/.ray/auth_token and `ray start` refuses to run without: one random token for the
# whole session, so every Ray the tests start (local or the shared cluster) and every process
# that joins one holds the same, and nothing is written under $HOME
import secrets as _secrets

os.environ.setdefault("RAY_AUTH_TOKEN", _secrets.token_hex(32))

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


# One Prefect API server for the whole session: every flow the tests run -- in this process or in
# a `vista` subprocess, which inherits PREFECT_API_URL -- reports to it, instead of each process
# starting Prefect's temporary server of its own (~10 s each). It starts when pytest is configured,
# before any test module imports Prefect, and boots while the tests are collected; the first test
# waits for it. VISTA_TEST_PREFECT_API=ephemeral leaves every process to its temporary server.
_PREFECT: dict = {}


# Two phases (scripts/run-tests): the suite in parallel workers (`-n 2`), then the tests marked
# `serial` -- those that measure a rate or a time (deploy rate floors, a command's stop) -- alone,
# with `--serial-only`. A plain `pytest` runs everything in one process, as before.
def pytest_addoption(parser) -> None:
    parser.addoption("--serial-only", action="store_true",
                     help="run only the tests marked serial (the second phase of scripts/run-tests)")


#: the longest test files, longest first (their summed durations in a parallel run): the parallel
#: phase hands files out in collection order, so these go first and the short ones fill in after
#: (longest-first keeps one long file from starting last and running alone at the end)
LONGEST_FIRST = ("test_learn_model.py", "test_vqa_build.py", "test_train_flows.py", "test_e2e_prefect_server.py",
                 "test_object_storage.py", "test_demo.py", "test_hostile_e2e.py", "test_flows_ingest.py",
                 "test_learn_train.py", "test_task_runner.py", "test_flows_faults.py")


def pytest_collection_modifyitems(config, items) -> None:
    parallel = bool(os.environ.get("PYTEST_XDIST_WORKER")) or bool(getattr(config.option, "numprocesses", None))
    serial_only = config.getoption("--serial-only")
    if not (parallel or serial_only):
        return
    keep, drop = [], []
    for item in items:
        (keep if (item.get_closest_marker("serial") is not None) == serial_only else drop).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep
    if parallel:  # stable: a file's tests keep their order
        rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
        items.sort(key=lambda it: rank.get(it.path.name, len(rank)))


def pytest_configure(config) -> None:
    if os.environ.get("VISTA_TEST_PREFECT_API", "") == "ephemeral" or os.environ.get("PREFECT_API_URL"):
        return  # (parallel workers inherit the controller's server through PREFECT_API_URL)
    import socket
    import subprocess
    import sys
    import uuid

    from vista_cli import reaper

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    home = _CACHE / "prefect-server"
    home.mkdir(parents=True, exist_ok=True)
    mark = uuid.uuid4().hex
    reaper.watch(mark)  # a killed pytest leaves no server behind
    env = {**os.environ, "PREFECT_HOME": str(home), "PREFECT_UI_ENABLED": "false", reaper.TOKEN_ENV: mark,
           "PREFECT_API_DATABASE_CONNECTION_URL": f"sqlite+aiosqlite:///{home / 'prefect.db'}"}
    prefect = Path(sys.executable).parent / "prefect"
    _PREFECT["proc"] = subprocess.Popen([str(prefect), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
                                        env=env, stdout=open(home / "server.log", "w"), stderr=subprocess.STDOUT,
                                        start_new_session=True)
    _PREFECT["url"] = os.environ["PREFECT_API_URL"] = f"http://127.0.0.1:{port}/api"


def pytest_unconfigure(config) -> None:
    proc = _PREFECT.pop("proc", None)
    if proc is not None and proc.poll() is None:
        import signal
        import subprocess

        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


@pytest.fixture(scope="session", autouse=True)
def prefect_api():
    """The session's Prefect API URL (None: each process uses a temporary server), once it answers."""
    proc, url = _PREFECT.get("proc"), os.environ.get("PREFECT_API_URL")
    if url is None:
        yield None
        return
    import time
    import urllib.request

    deadline = time.monotonic() + 300
    while True:
        try:
            urllib.request.urlopen(url + "/health", timeout=2).read()
            break
        except OSError:
            if (proc is not None and proc.poll() is not None) or time.monotonic() > deadline:
                raise RuntimeError(f"the tests' Prefect server did not start (log: {_CACHE / 'prefect-server' / 'server.log'})")
            time.sleep(0.3)
    yield url


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def free_port():
    """A function returning a loopback TCP port that is free right now (servers, Zenoh routers)."""
    import socket

    def pick() -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    return pick

@pytest.fixture(scope="session")
def ray_cluster(free_port):
    """The session's Ray cluster, "127.0.0.1:port": a head and a second node of one CPU each, started
    at first use (``ray start``, ~10 s) and shared by every test that runs a flow on Ray
    (``--ray-address``), instead of each run starting a local Ray of its own. Every process of the
    cluster carries this fixture's reaper mark in its environment, so it is ended exactly at the end
    (``vista_cli.reaper.sweep``) without ``ray stop``, which would end every Ray on the machine.
    Tests of a run's own local Ray (its start, its kill -9) keep ``--ray-num-cpus``. Its nodes and
    the `vista` processes that join it hold the session's ``RAY_AUTH_TOKEN`` (above)."""
    import shutil
    import subprocess
    import sys
    import uuid

    from vista_cli import reaper

    mark = uuid.uuid4().hex
    reaper.watch(mark)  # a killed pytest leaves no cluster behind
    # short folders: Ray's unix sockets live under the temp folder (path limit ~107 bytes)
    tmp = [Path(tempfile.mkdtemp(prefix="vray", dir="/tmp")) for _ in range(2)]
    env = {**os.environ, reaper.TOKEN_ENV: mark, "PYTHONPATH": str(REPO), "RAY_USAGE_STATS_ENABLED": "0",
           "RAY_prestart_worker_first_driver": "0"}  # as the README's commands
    env.pop("RAY_ADDRESS", None)
    ray = Path(sys.executable).parent / "ray"

    def start(*args: str) -> None:
        out = subprocess.run([str(ray), "start", *args, "--node-ip-address=127.0.0.1", "--num-cpus=1", "--num-gpus=0",
                              "--disable-usage-stats"], env=env, cwd=REPO, capture_output=True, text=True, timeout=180)
        assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]

    port = free_port()
    address = f"127.0.0.1:{port}"
    try:
        start("--head", f"--port={port}", f"--temp-dir={tmp[0]}", "--include-dashboard=false")
        start(f"--address={address}", f"--temp-dir={tmp[1]}")
        yield address
    finally:
        reaper.sweep(mark, {os.getpid()}, grace_s=5.0)
        for t in tmp:
            shutil.rmtree(t, ignore_errors=True)


# property tests draw the same examples on every run (reproducible CI), many of them
from hypothesis import settings as _hsettings

_hsettings.register_profile("vista", derandomize=True, deadline=None, print_blob=True)
_hsettings.load_profile("vista")


def score_into_catalog(source, catalog_dir, robot_names, run_id: str = "run-1", diagnostics_dir=None):
    """Score ``source`` on ``robot_names`` with the default settings through the ingest's own batch
    call (no Prefect, no Ray) and write the rows into a new catalog; returns (catalog, batch result)."""
    import robots
    from vista_core.catalog.store import Catalog
    from vista_core.ingest import list_refs, validate_batch
    from vista_core.precheck import PrecheckConfig
    from vista_core.replay.engine import ReplayParams
    from vista_core.scoring.aggregate import ScoreParams

    cat = Catalog(catalog_dir)
    res = validate_batch(list_refs(source), [str(robots.resolve(n)) for n in robot_names], PrecheckConfig(), ReplayParams(),
                         ScoreParams(), run_id, diagnostics_dir=None if diagnostics_dir is None else str(diagnostics_dir))
    cat.append("episodes", res.episode_rows, run_id)
    cat.append("scores", res.score_rows, run_id)
    return cat, res
