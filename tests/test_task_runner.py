"""The Ray task runner: workers report to this run's Prefect API, and batches are sized to the
cluster."""

from __future__ import annotations

import os

import pytest

from flows.ingest import MAX_AUTO_BATCH, batch_size


def test_automatic_batches_give_every_cpu_about_four_tasks():
    assert batch_size(2000, None, 2) == 200 and batch_size(1000, None, 2) == 125
    assert batch_size(30, None, 2) == 4 and batch_size(1, None, 64) == 1 and batch_size(0, None, 2) == 1
    assert batch_size(100_000, None, 64) == MAX_AUTO_BATCH  # 500 tasks
    assert batch_size(2000, 25, 2) == 25 and batch_size(30, 25, 2) == 4  # asked: at most, ~8 tasks when few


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
