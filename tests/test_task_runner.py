"""The Ray task runner: workers report to this run's Prefect API, and batches are sized to the
cluster (large first, then smaller)."""

from __future__ import annotations

import os

import pytest

from flows.ingest import MAX_AUTO_BATCH, MIN_AUTO_BATCH, batch_plan


def test_automatic_batches_are_large_first_then_ever_smaller_so_the_workers_finish_together():
    # guided self-scheduling, worked by hand: each task takes ceil(left / cpus), 20..min(200, n / 8)
    assert batch_plan(2000, None, 2) == [200] * 9 + [100, 50, 25, 25]  # 2000-1800 = 200 -> 100 -> 50 -> 25+25
    assert batch_plan(400, None, 2) == [50] * 7 + [25, 25]  # hi = ceil(400 / 8) = 50
    assert batch_plan(30, None, 2) == [4] * 7 + [2]  # hi = lo = ceil(30 / 8) = 4
    assert batch_plan(1, None, 64) == [1] and batch_plan(0, None, 2) == []
    big = batch_plan(100_000, None, 64)
    assert sum(big) == 100_000 and big[0] == MAX_AUTO_BATCH and min(big) == MIN_AUTO_BATCH
    assert big == sorted(big[:-1], reverse=True) + big[-1:] and big[-1] < 2 * MIN_AUTO_BATCH  # never grows back
    for n, cpus in ((2000, 2), (10_000, 2), (777, 3), (41, 1), (5, 4)):
        plan = batch_plan(n, None, cpus)
        assert sum(plan) == n and all(p >= 1 for p in plan)


def test_an_asked_batch_size_is_kept_but_leaves_every_worker_work():
    assert batch_plan(2000, 25, 2) == [25] * 80
    assert batch_plan(30, 25, 2) == [4] * 7 + [2]  # ~8 tasks when there are few episodes
    assert batch_plan(10, 3, 2) == [2] * 5


def test_only_workers_on_this_machine_get_the_loopback_api_url():
    from flows.runners import _local

    assert all(_local(a) for a in ("", "auto", "127.0.0.1:6379", "localhost:6379", "ray://127.0.0.1:10001"))
    assert not any(_local(a) for a in ("10.0.0.5:6379", "ray-head:6379", "ray://head.cluster:10001"))


@pytest.mark.slow
def test_ray_workers_use_the_runs_ephemeral_prefect_api(tmp_path, monkeypatch):
    """In Prefect's ephemeral mode the settings hold no API URL; the runner must hand the temporary
    server's URL to the workers, or each worker starts a server of its own (15-20 s here)."""
    from prefect import flow, task
    from prefect.client.orchestration import get_client

    from flows.runners import ray_runner

    monkeypatch.delenv("PREFECT_API_URL", raising=False)

    @task
    def worker_api() -> str | None:
        return os.environ.get("PREFECT_API_URL")

    @flow
    def inner() -> tuple[str | None, str]:
        with get_client(sync_client=True) as client:
            mine = str(client.api_url).rstrip("/")
        return worker_api.submit().result(), mine

    @flow
    def outer() -> tuple[str | None, str]:
        return inner.with_options(task_runner=ray_runner("", 1))()

    theirs, mine = outer()
    assert mine.startswith("http://127.0.0.1:") and theirs == mine


def test_auto_runner_runs_small_sources_in_process():
    from flows.runners import LOCAL_MAX_EPISODES, runner_kind

    asked = []

    def count(n):
        asked.append(n)
        return n_episodes

    for n_episodes, want in ((1, "local"), (LOCAL_MAX_EPISODES, "local"), (LOCAL_MAX_EPISODES + 1, "ray")):
        assert runner_kind("auto", "", None, count) == want
    assert asked == [LOCAL_MAX_EPISODES] * 3  # the source is counted only up to the limit
    n_episodes = 1
    assert runner_kind("auto", "127.0.0.1:6379", None, count) == "ray"  # an address or a CPU count asks for Ray
    assert runner_kind("auto", "", 2, count) == "ray"
    assert runner_kind("ray", "", None, count) == "ray" and runner_kind("local", "10.0.0.5:6379", 4, count) == "local"
    assert len(asked) == 3  # nothing counted when the answer does not depend on it


def test_a_warm_pool_is_keyed_by_its_code_and_its_workers_environment(tmp_path, monkeypatch):
    """An edited file (size or mtime) or another worker environment (another API) is another pool."""
    import flows.warm_pool as wp

    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "notes.txt").write_text("not code")
    env = {"PREFECT_API_URL": "http://127.0.0.1:4200/api"}
    key = wp.pool_key(env, roots=("pkg",), repo=tmp_path)
    assert len(key) == 20 and key == wp.pool_key(dict(env), roots=("pkg",), repo=tmp_path)
    assert wp.pool_key({"PREFECT_API_URL": "http://127.0.0.1:4201/api"}, roots=("pkg",), repo=tmp_path) != key
    (pkg / "notes.txt").write_text("other notes")  # not code: the same pool
    assert wp.pool_key(env, roots=("pkg",), repo=tmp_path) == key
    (pkg / "a.py").write_text("x = 22\n")
    assert wp.pool_key(env, roots=("pkg",), repo=tmp_path) != key


def test_a_warm_pool_needs_a_cluster_and_a_lasting_api(monkeypatch):
    """Warm workers only for a Ray address with a Prefect server that outlives the run (a temporary
    API's URL is new every run); otherwise, and with 0 idle minutes, plain Ray tasks."""
    from prefect.settings import PREFECT_API_URL, temporary_settings
    from prefect_ray import RayTaskRunner

    from flows.runners import ray_runner
    from flows.warm_pool import WarmPoolTaskRunner

    with temporary_settings({PREFECT_API_URL: "http://127.0.0.1:4200/api"}):
        warm = ray_runner("127.0.0.1:6379", None, 300.0)
        assert isinstance(warm, WarmPoolTaskRunner) and warm.idle_s == 300.0
        assert type(ray_runner("127.0.0.1:6379", None, 0.0)) is RayTaskRunner
        assert type(ray_runner("", 2, 300.0)) is RayTaskRunner  # a local Ray ends with the run
        clone = warm.duplicate()
        assert isinstance(clone, WarmPoolTaskRunner) and clone.idle_s == 300.0 and clone == warm
        import pickle

        assert pickle.loads(pickle.dumps(warm)).idle_s == 300.0  # a task's context carries the runner


def test_the_warm_pools_task_context_is_prefects_own_with_the_settings_dumped_once():
    """The runner keeps the settings' dump between submits (~20 ms each); what it hands a worker
    must stay exactly what Prefect's ``serialize_context`` gives (a Prefect upgrade that changes
    the context's keys fails here)."""
    from uuid import uuid4

    from prefect import flow, tags, task
    from prefect.context import serialize_context

    from flows.warm_pool import serialized_context

    @task
    def noop(x: int) -> int:
        return x

    @flow
    def probe() -> list[bool]:
        cache: dict = {}
        same = []
        with tags("vista-probe"):
            for _ in range(2):  # the second call from the cache
                kwargs = {"task": noop, "task_run_id": uuid4(), "task_inputs": {"x": set()}, "copy_to_child_ctx": True}
                ours = serialized_context(kwargs, cache)
                same.append(ours == serialize_context(asset_ctx_kwargs=kwargs) and ours["tags_context"] != {})
        return same + [cache["value"] == serialize_context()["settings_context"] != {}]

    assert probe() == [True, True, True]


def test_a_warm_worker_builds_the_runs_settings_once_and_one_api_client_per_task(monkeypatch):
    """Prefect's task engine rebuilds the run's settings from their dump (~0.19 s) and opens two
    API clients (~0.04 s each) for every task; a warm worker (``KeptContext``) builds the settings
    once per dump and opens one client per task, and the tasks still run and complete as before."""
    from concurrent.futures import ThreadPoolExecutor
    from uuid import uuid4

    from prefect import flow, task
    from prefect.client.orchestration import SyncPrefectClient
    from prefect.settings import get_current_settings

    from flows.warm_pool import KeptContext, serialized_context

    clients: list = []
    real_init = SyncPrefectClient.__init__

    def counted_init(self, *args, **kwargs):  # the real client, counted
        clients.append(self)
        real_init(self, *args, **kwargs)

    monkeypatch.setattr(SyncPrefectClient, "__init__", counted_init)

    @task
    def double(x: int) -> tuple[int, int]:
        return 2 * x, id(get_current_settings())

    @flow
    def probe() -> tuple[list, KeptContext]:
        kept, cache, out = KeptContext(), {}, []
        for x in (1, 2):
            run_id = uuid4()
            context = serialized_context({"task": double, "task_run_id": run_id, "task_inputs": {"x": set()},
                                          "copy_to_child_ctx": True}, cache)
            before = len(clients)
            with ThreadPoolExecutor(1) as pool:  # a thread starts with no Prefect context, as a worker's does
                state = pool.submit(kept.run, {"task": double, "task_run_id": run_id, "parameters": {"x": x},
                                               "wait_for": None, "dependencies": None, "context": context}).result()
            out.append((state.is_completed(), state.result(), len(clients) - before))
        return out, kept

    out, kept = probe()
    settings_id = id(kept._settings.settings)
    assert out == [(True, (2, settings_id), 1), (True, (4, settings_id), 1)]
