"""Task runners: a local Ray, a Ray cluster by address, or this process for small inputs."""

from __future__ import annotations

import os
from typing import Any, Callable

#: "auto" runs a source of at most this many episodes in this process: starting a local Ray and its
#: workers' imports cost about 15 s here, more than the work of a few episodes
LOCAL_MAX_EPISODES = 8


def runner_kind(asked: str, address: str, num_cpus: int | None, count_upto: Callable[[int], int]) -> str:
    """"ray" or "local" for the runner setting ``asked`` (auto / ray / local). ``auto`` is local when
    no Ray address or CPU count was given and ``count_upto(LOCAL_MAX_EPISODES)`` -- the number of
    episodes, counted up to one more than the limit -- is within :data:`LOCAL_MAX_EPISODES`."""
    if asked in ("ray", "local"):
        return asked
    if address or num_cpus:
        return "ray"
    return "local" if count_upto(LOCAL_MAX_EPISODES) <= LOCAL_MAX_EPISODES else "ray"


def task_runner(asked: str, address: str, num_cpus: int | None, source: str, format: str | None = None,
                options=None) -> tuple[str, Any]:
    """(kind, Prefect task runner) for a flow over ``source``: :func:`runner_kind` with the source's
    episodes counted lazily (listing stops one past :data:`LOCAL_MAX_EPISODES`)."""
    from itertools import islice

    from vista_core.formats.refs import iter_refs

    kind = runner_kind(asked, address, num_cpus, lambda n: sum(1 for _ in islice(iter_refs(source, format, options), n + 1)))
    return kind, make_runner(kind, address, num_cpus)


def make_runner(kind: str, address: str = "", num_cpus: int | None = None):
    """The Prefect task runner for ``kind`` ("ray": :func:`ray_runner`; "local": :func:`local_runner`)."""
    return ray_runner(address, num_cpus) if kind == "ray" else local_runner()


def local_runner():
    """Prefect's thread-pool runner with one worker: the tasks run one after another in this
    process (their states still reported to the API)."""
    from prefect.task_runners import ThreadPoolTaskRunner

    return ThreadPoolTaskRunner(max_workers=1)


def _ephemeral_api_url() -> str | None:
    """The URL of the temporary API server this process runs (Prefect's ephemeral mode), if any.
    Settings say nothing in that mode; without it every Ray worker would start a server of its own
    (15-20 s each here, on the same database) and its task runs would not reach this run's server."""
    from prefect.client.orchestration import get_client

    try:
        with get_client(sync_client=True) as client:
            return str(client.api_url).rstrip("/") or None
    except Exception:  # no server reachable: the workers fall back to Prefect's own default
        return None


def _local(address: str) -> bool:
    """A Ray address on this machine (the temporary API server listens on loopback only: workers on
    other machines cannot reach it and start their own; run a Prefect server for a real cluster)."""
    host = address.split("://")[-1].rsplit(":", 1)[0] if address else ""
    return host in ("", "auto", "local", "127.0.0.1", "localhost")


def ray_runner(address: str = "", num_cpus: int | None = None):
    """Prefect-ray's ``RayTaskRunner`` for ``address`` ("" = start a local Ray). Workers get this
    process's Prefect API URL (so they report to the same server instead of starting their own) and
    its cache settings. A cluster that is kept running (``ray start --head``) is how a deployment
    keeps its nodes warm between runs; every run's tasks are fresh Ray tasks on it."""
    from prefect.settings import get_current_settings
    from prefect_ray import RayTaskRunner

    # not VISTA_RUN_TOKEN: a cluster's own workers must never look like this run's (vista_cli.reaper)
    env = {k: v for k, v in os.environ.items() if k.startswith(("PREFECT_", "HF_", "VISTA_", "MUJOCO_")) and k != "VISTA_RUN_TOKEN"}
    server = get_current_settings().api.url
    api = server or (_ephemeral_api_url() if _local(address) else None)
    if api:
        env["PREFECT_API_URL"] = str(api)
    env.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    init = {"include_dashboard": False, "runtime_env": {"env_vars": env}, "log_to_driver": False,
            "logging_level": os.environ.get("VISTA_RAY_LOGGING_LEVEL", "INFO")}
    if address:
        return RayTaskRunner(address=address, init_kwargs=init)
    if num_cpus:
        init["num_cpus"] = num_cpus
    return RayTaskRunner(init_kwargs=init)
