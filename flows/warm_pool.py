"""Warm Ray workers that outlive a run, for flows on a Ray cluster that is already running.

Ray gives every job (every run) fresh worker processes, and each pays ~3 CPU-s before its first
task: importing Ray, Prefect, MuJoCo and the pipeline, loading the robots. On 2 CPUs that is ~4 %
of a 2,000-episode ingest. :class:`WarmPoolTaskRunner` sends each Prefect task to a pool of
detached Ray actors instead -- one per CPU of every alive node (namespace :data:`NAMESPACE`) --
which keep what they imported and loaded from one run to the next. Each task still runs through
Prefect's task engine in the actor (its task run, states, retries and logs on the API), exactly
as :class:`prefect_ray.RayTaskRunner` runs it in a plain Ray task.

- **Keyed by code and environment**: an actor's name carries a key of the interpreter, every
  ``.py`` / ``.c`` file of this checkout's packages (path, size, mtime) and the environment the run
  gives its workers (the Prefect API among it), so an edited checkout or another API never runs on
  an old worker; it gets a pool of its own and the old one ends itself when idle.
- **Idle exit**: an actor ends itself after ``idle_s`` without a call.
- **No CPU reservation**: the actors hold 0 CPUs, so an idle pool never keeps other Ray work (or a
  pool of other code) from being scheduled. The runner gives each actor one of its tasks at a
  time and the next queued task to whichever finishes first (nodes interleaved), so the pool's
  concurrency is the cluster's CPU count and a slower node never holds up the end of a run.
- **Failure**: a task whose actor died (killed, out of memory, its node lost) runs again as a
  plain Ray task (Ray's own task retry, which an actor call does not have), and a new actor takes
  the dead one's name and place (once per place in a run: its node may be gone).

Used for runs given a Ray address; a run that starts its own local Ray gains nothing from actors
that would end with it, and uses plain Ray tasks.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Iterable
from uuid import uuid4

import ray
import prefect.context as prefect_context
from prefect.states import State, exception_to_crashed_state
from prefect.utilities.asyncutils import run_coro_as_sync
from prefect.utilities.engine import collect_task_run_inputs_sync
from prefect_ray import RayTaskRunner
from prefect_ray.context import RemoteOptionsContext
from prefect_ray.task_runners import PrefectRayFuture
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from vista_core.code_key import code_key

#: the Ray namespace of every pool (one cluster may hold pools of several checkouts)
NAMESPACE = "vista-warm"
#: the packages whose code a pool runs (the flows' tasks are pickled by reference to them)
CODE_ROOTS = ("vista_cli", "vista_core", "robots", "tasks", "flows")


def pool_key(env_vars: dict[str, str], roots: Iterable[str] = CODE_ROOTS, repo: Path | None = None) -> str:
    """20 hex digits: :func:`vista_core.code_key.code_key` of ``roots`` (of ``repo``, default this
    checkout) and ``env_vars`` (the workers' environment)."""
    return code_key(roots, json.dumps(env_vars, sort_keys=True), repo)


def serialized_context(asset_ctx_kwargs: dict[str, Any], cache: dict[str, Any]) -> dict[str, Any]:
    """What :func:`prefect.context.serialize_context` returns, with the settings' part kept in
    ``cache`` for as long as the same settings object is current: dumping Prefect's settings is
    ~20 ms of every submit and a run's settings do not change under it (a test holds this equal
    to Prefect's own)."""
    settings = prefect_context.SettingsContext.get()
    if cache.get("of") is not settings:
        cache.update(of=settings, value=settings.serialize() if settings else {})
    engine, task_run, tags = (prefect_context.EngineContext.get(), prefect_context.TaskRunContext.get(),
                              prefect_context.TagsContext.get())
    deployment_id = prefect_context._deployment_id.get()
    return {"flow_run_context": engine.serialize() if engine else {},
            "task_run_context": task_run.serialize() if task_run else {},
            "tags_context": tags.serialize() if tags else {},
            "settings_context": cache["value"],
            "asset_context": prefect_context.AssetContext.from_task_and_inputs(**asset_ctx_kwargs).serialize(),
            "deployment_id": str(deployment_id) if deployment_id else None,
            "deployment_parameters": prefect_context._deployment_parameters.get()}


class KeptContext:
    """What a warm worker keeps from one task to the next so that Prefect's task engine does not
    rebuild it for each (measured per task on this machine: ~0.19 s of pydantic-settings work to
    build the run's settings from their dump, ~0.04 s for each of the two API clients, each
    loading the CA bundle into a new SSL context).

    :meth:`run` is ``RayTaskRunner._run_prefect_task(**kwargs)`` with the settings built once per
    distinct dump (the same environment builds the same settings from it) and handed to
    ``hydrated_context`` ready-made, and one API client per task: a client context entered
    around the engine, which ``hydrated_context`` and the engine then both use."""

    def __init__(self) -> None:
        self._key: str | None = None
        self._settings: Any = None

    def settings(self, dump: dict[str, Any] | None):
        """A :class:`prefect.context.SettingsContext` of ``dump`` (built on the first call with
        that dump; None for an empty dump)."""
        if not dump:
            return None
        key = json.dumps(dump, sort_keys=True, default=str)
        if key != self._key:
            self._settings, self._key = prefect_context.SettingsContext(**dump), key
        return self._settings

    def run(self, kwargs: dict[str, Any]) -> Any:
        context = kwargs.get("context") or {}
        kept = self.settings(context.get("settings_context"))
        if kept is None:
            return RayTaskRunner._run_prefect_task(**kwargs)
        ready = {"profile": kept.profile, "settings": kept.settings}
        with prefect_context.SettingsContext(**ready), prefect_context.SyncClientContext():
            return RayTaskRunner._run_prefect_task(**{**kwargs, "context": {**context, "settings_context": ready}})


@ray.remote(num_cpus=0, max_restarts=0, concurrency_groups={"control": 1})
class WarmWorker:
    """One warm worker process. ``run`` executes a Prefect task (one at a time: the default group's
    concurrency is 1); ``touch`` answers at once from its own group, even while a task runs."""

    def __init__(self, idle_s: float) -> None:
        self.idle_s = float(idle_s)
        self.started = time.time()
        self.last = time.monotonic()
        self.busy = 0
        self.calls = 0
        self.kept = KeptContext()
        threading.Thread(target=self._watch, name="vista-warm-idle", daemon=True).start()

    def _watch(self) -> None:
        """End this actor once it has had no call for ``idle_s`` (checked every few seconds)."""
        every = min(5.0, max(0.2, self.idle_s / 4))
        while True:
            time.sleep(every)
            if self.busy == 0 and time.monotonic() - self.last > self.idle_s:
                try:
                    ray.kill(ray.get_runtime_context().current_actor, no_restart=True)
                except Exception:  # noqa: BLE001 - no longer reachable through Ray: leave the process
                    os._exit(0)
                return

    def run(self, **kwargs: Any) -> Any:
        """:meth:`RayTaskRunner._run_prefect_task` in this process, through :class:`KeptContext`
        (the task's final state; a task with upstream futures never comes here: it runs as a plain
        Ray task)."""
        self.busy += 1
        try:
            return self.kept.run(kwargs)
        finally:
            self.busy -= 1
            self.calls += 1
            self.last = time.monotonic()

    @ray.method(concurrency_group="control")
    def touch(self) -> dict[str, Any]:
        """Resets the idle clock; this worker's pid, node, start time (epoch s) and calls served."""
        self.last = time.monotonic()
        return {"pid": os.getpid(), "node": ray.get_runtime_context().get_node_id(), "started": self.started,
                "calls": self.calls}


class WarmFuture(PrefectRayFuture):
    """A task's future on the warm pool. Its Ray reference comes when the runner hands the task to
    a free worker (:meth:`WarmPoolTaskRunner._pump`); if that worker dies, the task runs again as
    a plain Ray task (``fallback``), once."""

    def __init__(self, task_run_id, fallback, wrapped_future=None) -> None:
        super().__init__(task_run_id=task_run_id, wrapped_future=wrapped_future)
        self._fallback = fallback
        self._assigned = threading.Event()
        self._callbacks: list[Any] = []
        if wrapped_future is not None:
            self._assigned.set()

    def _assign(self, ref) -> None:
        self._wrapped_future = ref
        self._assigned.set()
        for fn in self._callbacks:
            ref._on_completed(fn)

    @property
    def wrapped_future(self):
        self._assigned.wait()
        return self._wrapped_future

    def _get(self, timeout: float | None) -> Any:
        t0 = time.monotonic()
        if not self._assigned.wait(timeout):
            raise ray.exceptions.GetTimeoutError(f"task run {self.task_run_id} is still waiting for a warm worker")
        left = None if timeout is None else max(0.0, timeout - (time.monotonic() - t0))
        try:
            return ray.get(self._wrapped_future, timeout=left)
        except ray.exceptions.RayActorError:
            if self._fallback is None:
                raise
            self._wrapped_future, self._fallback = self._fallback(), None
            return ray.get(self._wrapped_future, timeout=timeout)

    def wait(self, timeout: float | None = None) -> None:
        try:
            result = self._get(timeout)
        except ray.exceptions.GetTimeoutError:
            return
        except Exception as exc:  # noqa: BLE001 - as the plain Ray future: the task crashed
            result = run_coro_as_sync(exception_to_crashed_state(exc))
        if isinstance(result, State):
            self._final_state = result

    def result(self, timeout: float | None = None, raise_on_failure: bool = True) -> Any:
        if not self._final_state:
            try:
                value = self._get(timeout)
            except ray.exceptions.GetTimeoutError as exc:
                raise TimeoutError(f"Task run {self.task_run_id} did not complete within {timeout} seconds") from exc
            if not isinstance(value, State):
                return value
            self._final_state = value
        out = self._final_state.result(raise_on_failure=raise_on_failure)
        return run_coro_as_sync(out) if hasattr(out, "__await__") else out

    def add_done_callback(self, fn) -> None:
        if self._final_state or self._assigned.is_set():
            return super().add_done_callback(fn)
        self._callbacks.append(lambda _ref: fn(self))


class WarmPoolTaskRunner(RayTaskRunner):
    """:class:`RayTaskRunner` on a running cluster whose tasks run on the warm pool (module
    docstring). ``idle_s``: how long the pool's actors wait for the next call before ending.

    Dispatch is dynamic, as Ray's own for plain tasks: each worker has one of this run's tasks at a
    time, and the next queued task goes to whichever worker finishes first (a thread of this
    runner waits on the tasks in flight), so a slower node or a longer batch never leaves the
    others idle at the end."""

    def __init__(self, address: str | None = None, init_kwargs: dict[str, Any] | None = None, idle_s: float = 300.0):
        super().__init__(address=address, init_kwargs=init_kwargs)
        self.idle_s = float(idle_s)
        self._reset()

    def _reset(self) -> None:
        self._lock = threading.Lock()
        self._actors: list[Any] | None = None
        self._touched: list[Any] = []
        self._acquired_at = 0.0
        self._key = ""
        self._slots: list[tuple[str, str]] = []  # (actor name, node id) of each worker
        self._replaced: set[int] = set()
        self._free: deque[int] = deque()  # indexes of this run's idle workers
        self._inflight: dict[Any, int] = {}  # Ray reference -> the worker running it
        self._queue: deque[tuple[WarmFuture, dict[str, Any]]] = deque()
        self._thread: threading.Thread | None = None
        self._stopped = False
        self._settings_dump: dict[str, Any] = {}

    def __getstate__(self) -> dict[str, Any]:
        """Settings only: the flow that a task's context carries holds this runner, and a worker
        needs neither its lock nor the pool's handles."""
        live = ("_lock", "_actors", "_touched", "_free", "_inflight", "_queue", "_thread", "_ray_context", "_slots",
                "_replaced", "_settings_dump")
        return {k: v for k, v in self.__dict__.items() if k not in live}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._ray_context = None
        self._reset()

    def duplicate(self) -> "WarmPoolTaskRunner":
        return type(self)(address=self.address, init_kwargs=self.init_kwargs, idle_s=self.idle_s)

    def _env(self) -> dict[str, str]:
        return dict((self.init_kwargs.get("runtime_env") or {}).get("env_vars") or {})

    def _pool(self) -> list[Any]:
        """The pool's actor handles, nodes interleaved (created where missing; once per run).
        Called with the lock held."""
        if self._actors is None:
            env = self._env()
            key = pool_key(env)
            nodes = [(n["NodeID"], int(n.get("Resources", {}).get("CPU", 0))) for n in ray.nodes() if n.get("Alive")]
            self._acquired_at = time.time()
            self._slots = [(f"{key}-{node[:16]}-{i}", node) for i in range(max((c for _, c in nodes), default=0))
                           for node, cpus in nodes if i < cpus]
            actors = [self._actor(i) for i in range(len(self._slots))]
            self._key = key
            self._touched = [a.touch.remote() for a in actors]  # resets each one's idle clock
            self._free = deque(range(len(actors)))
            self._actors = actors
        return self._actors

    def _actor(self, i: int):
        """The warm worker of slot ``i`` (its name and node), started if it is not running."""
        name, node = self._slots[i]
        return WarmWorker.options(name=name, namespace=NAMESPACE, lifetime="detached", get_if_exists=True,
                                  runtime_env={"env_vars": self._env()},
                                  scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)).remote(self.idle_s)

    def summary(self, timeout_s: float = 0.5) -> dict[str, Any]:
        """``{"actors", "reused", "pool"}``: the pool's size in this run, how many of its actors
        were already running when the run took the pool (0 when the run submitted nothing), and the
        pool's key (the prefix of its actors' names in :data:`NAMESPACE`). An actor still starting
        (its touch unanswered after ``timeout_s``) is new: the run does not wait for it."""
        if not self._touched:
            return {"actors": 0, "reused": 0, "pool": ""}
        ready, _ = ray.wait(self._touched, num_returns=len(self._touched), timeout=timeout_s)
        reused = 0
        for ref in ready:
            try:
                reused += ray.get(ref)["started"] < self._acquired_at
            except ray.exceptions.RayError:  # that actor died: its tasks ran as plain Ray tasks
                pass
        return {"actors": len(self._touched), "reused": reused, "pool": self._key}

    def submit(self, task, parameters: dict[str, Any], wait_for=None, dependencies=None):
        if not self._started:
            raise RuntimeError("The task runner must be started before submitting work.")
        _, upstream = self._exchange_prefect_for_ray_futures(parameters)
        if RemoteOptionsContext.get().current_remote_options or upstream or wait_for:
            # resources asked for, or upstream futures to wait on: Ray schedules it as a plain task
            return super().submit(task, parameters, wait_for=wait_for, dependencies=dependencies)
        with self._lock:
            if not self._pool():  # a cluster without CPUs: a plain task waits for one, as it would
                return super().submit(task, parameters, wait_for=wait_for, dependencies=dependencies)
        task_run_id = uuid4()
        task_inputs = {k: collect_task_run_inputs_sync(v, future_cls=PrefectRayFuture) for k, v in parameters.items()}
        context = serialized_context({"task": task, "task_run_id": task_run_id, "task_inputs": task_inputs,
                                      "copy_to_child_ctx": True}, self._settings_dump)
        kwargs = {"task": task, "task_run_id": task_run_id, "parameters": parameters, "wait_for": None,
                  "dependencies": dependencies, "context": context}

        def fallback():
            return ray.remote(RayTaskRunner._run_prefect_task).options(name=task.name).remote(**kwargs)

        future = WarmFuture(task_run_id, fallback)
        with self._lock:
            self._queue.append((future, kwargs))
            self._pump()
            if self._thread is None:
                self._thread = threading.Thread(target=self._watch_inflight, name="vista-warm-dispatch", daemon=True)
                self._thread.start()
        return future

    def _pump(self) -> None:
        """Hand queued tasks to idle workers; with every worker lost, to plain Ray tasks. Called
        with the lock held."""
        while self._queue and (self._free or not self._inflight):
            future, kwargs = self._queue.popleft()
            if not self._free:  # no worker left: the rest run as plain tasks
                ref, future._fallback = future._fallback(), None
            else:
                i = self._free.popleft()
                ref = self._actors[i].run.options(name=kwargs["task"].name).remote(**kwargs)
                self._inflight[ref] = i
            future._assign(ref)

    def _watch_inflight(self) -> None:
        """Frees each worker as its task ends (a worker that died stays out) and pumps the queue;
        ends when nothing is queued or in flight, or the runner exits."""
        while True:
            with self._lock:
                refs = list(self._inflight)
                if self._stopped or not (refs or self._queue):
                    self._thread = None
                    return
            ready, _ = ray.wait(refs, num_returns=1, timeout=0.5) if refs else ([], [])
            with self._lock:
                for ref in ready:
                    i = self._inflight.pop(ref)
                    try:
                        ray.get(ref, timeout=0)
                        self._free.append(i)
                    except ray.exceptions.RayActorError:  # gone: its task falls back in its future
                        if i not in self._replaced:  # a new worker in its place, once a run (its node may be gone)
                            self._replaced.add(i)
                            self._actors[i] = self._actor(i)
                            self._free.append(i)
                    except Exception:  # noqa: BLE001 - the task's own failure: the worker is fine
                        self._free.append(i)
                self._pump()

    def __exit__(self, *exc_info: Any):
        with self._lock:
            self._stopped = True
        return super().__exit__(*exc_info)
