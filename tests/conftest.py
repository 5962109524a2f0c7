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
os.environ.setdefault("MPLCONFIGDIR", str(_CACHE / "mpl"))
os.environ.setdefault("PREFECT_HOME", str(_CACHE / "prefect"))
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")  # a loaded 2-core machine
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
os.environ["VISTA_WARM_DIR"] = str(_CACHE / "warm")  # a warm scorer the developer runs never serves the tests

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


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
