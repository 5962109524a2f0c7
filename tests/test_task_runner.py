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
    from prefect.settings import PREFECT_API_URL, temporary_settings

    from flows.runners import ray_runner

    monkeypatch.delenv("PREFECT_API_URL", raising=False)  # the session's server (conftest) is not in this run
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

    with temporary_settings(restore_defaults={PREFECT_API_URL}):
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
