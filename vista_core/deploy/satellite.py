"""Satellite: a compute-node daemon that runs the policy for the robots the host assigns it.

Idle until the host queries ``vista/satellites/<id>/config`` with a JSON
:class:`~vista_core.deploy.protocol.SatelliteConfig`; it then builds the policy from the model
config (:mod:`vista_core.deploy.policies`) in a worker thread, subscribes to its robots'
observations and acks (``{"ok": true, "generation": g, "model_version": v}``) once ready.

Observations are checked before any policy sees them (:mod:`vista_core.deploy.admission`):
each robot's key has a token bucket (twice its ``obs_hz``, checked before decoding, so a flood from
one key costs a look-up per message and never another robot's inference); the robot id must be the
key's, the state must have the robot's ``state_dim`` values and every image be
``(image_size, image_size, 3)`` uint8 (both sent by the host with the assignment); the timestamp
must be within the clock-skew bound of now and no older than ``max_age_s``; ``seq`` must be
possible for the robot's ``epoch`` (its process start) at that rate. The newest *received* valid
observation is the one answered, so no forged seq or date can make the real ones after it look
old: a bad message costs only itself. A rejected observation is counted per robot and reason; a
policy that raises on a batch loses that batch, never the satellite. Its loop takes the newest
observation of every assigned robot that has one it has not answered, runs them as one batch
(at most ``max_batch``), and publishes one :class:`ActionChunk` per robot on
``vista/robots/<id>/chunk``. A ``vista.model_published`` message for the model it follows makes
it load the new weights in the background and swap them in between two batches, so robots switch
model version without the loop stopping. It declares ``vista/alive/satellites/<id>`` and
publishes :class:`Health` (assigned robots, batch sizes, inference latency, model version).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import queue
import threading
import time
from typing import Any

import numpy as np

from vista_core.deploy import protocol as P
from vista_core.deploy.admission import RateLimiter, admit, seq_problem, timestamp_problem
from vista_core.deploy.policies import DeployPolicy, build_policy
from vista_core.deploy.session import payload_bytes

log = logging.getLogger("vista.deploy.satellite")
MAX_CAMERAS = 8
OBS_RATE_FACTOR = 2.0  # a robot's key may deliver at most this many times its obs_hz (token bucket)
OBS_BURST = 5


class Satellite:
    def __init__(self, session: Any, satellite_id: str, health_period_s: float = 0.25):
        self.session, self.id, self.health_period_s = session, P.check_id(satellite_id, "satellite_id"), health_period_s
        self.lock = threading.Lock()
        self._fresh = threading.Event()  # set by each new observation
        self.config: P.SatelliteConfig | None = None
        self.policy: DeployPolicy | None = None
        self.robots: dict[str, dict[str, Any]] = {}
        self.latest: dict[str, P.Observation] = {}
        self.pending: set[str] = set()  # robots whose latest observation is not answered yet
        self.gates: dict[str, RateLimiter] = {}
        self.subs: dict[str, Any] = {}
        self.batch_sizes: collections.Counter = collections.Counter()
        self.latency_ms: collections.deque[float] = collections.deque(maxlen=500)
        self.chunks_sent = 0
        self.rejected_obs = 0
        self.rejected_by_robot: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
        self.received_ns: dict[str, int] = {}  # robot -> when its latest observation arrived
        self.infer_errors = 0
        self.reloads = 0
        self.announcements = 0
        self._pub_health = session.declare_publisher(P.key_health("satellites", self.id))
        self._pubs: dict[str, Any] = {}
        self._config_queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._config_worker, name=f"config-{self.id}", daemon=True).start()
        self._cfg_q = session.declare_queryable(P.key_config(self.id), self._on_config)
        self._models = session.declare_subscriber(P.KEY_MODELS, self._guard(self._on_published))
        self._token = session.liveliness().declare_token(P.key_alive("satellites", self.id))

    # --- configuration -------------------------------------------------------------------------
    def _on_config(self, query: Any) -> None:
        """Zenoh thread: hand the query to the configuration worker (building a policy can take
        long — imports, weights — and must not hold up Zenoh's threads); it replies when done."""
        self._config_queue.put(query)

    def _config_worker(self) -> None:
        while True:
            query = self._config_queue.get()
            if query is None:
                return
            try:
                self._configure(query)
            finally:
                query.drop()  # finalize now: nothing (a logged exception, say) may keep the host waiting

    def _configure(self, query: Any) -> None:
        try:
            cfg = P.SatelliteConfig.from_json(payload_bytes(query.payload))
            if cfg.satellite_id != self.id:
                raise P.ProtocolError(f"configuration for {cfg.satellite_id!r} sent to {self.id!r}")
            same_model = self.config is not None and self.config.model == cfg.model and self.policy is not None
            policy = self.policy if same_model else build_policy(cfg.model)
            self._apply(cfg, policy)
            ack = {"ok": True, "generation": cfg.generation, "model_version": policy.version}
        except Exception as exc:  # a bad configuration is answered, never fatal
            ack = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            log.warning("satellite %s: configuration rejected: %s", self.id, ack["error"])
        query.reply(query.key_expr, json.dumps(ack).encode())

    def _apply(self, cfg: P.SatelliteConfig, policy: DeployPolicy) -> None:
        wanted = {r["robot_id"]: r for r in cfg.robots}
        with self.lock:
            for rid in [r for r in self.subs if r not in wanted]:
                self.subs.pop(rid).undeclare()
                self._pubs.pop(rid).undeclare()
                self.latest.pop(rid, None)
                self.pending.discard(rid)
                self.gates.pop(rid, None)
            for rid, spec in wanted.items():
                hz = float(spec.get("obs_hz", 10.0))
                self.gates[rid] = RateLimiter(OBS_RATE_FACTOR * hz, OBS_BURST)
                if rid not in self.subs:
                    self._pubs[rid] = self.session.declare_publisher(P.key_chunk(self.id, rid))
                    self.subs[rid] = self.session.declare_subscriber(P.key_obs(rid), lambda s, rid=rid: self._on_obs(rid, s))
            self.robots, self.config, self.policy = wanted, cfg, policy

    def _reject(self, rid: str, reason: str) -> None:
        with self.lock:
            self.rejected_obs += 1
            counts = self.rejected_by_robot[rid]
            counts[reason.split(":")[0]] += 1
            first = sum(counts.values()) == 1
        (log.warning if first else log.debug)("satellite %s: observation of %s rejected: %s", self.id, rid, reason)

    def _guard(self, callback):
        """``callback`` for a Zenoh thread: what it raises is counted (``internal``), never raised into Zenoh."""
        def run(sample: Any) -> None:
            try:
                callback(sample)
            except Exception as exc:  # noqa: BLE001
                self._reject("internal", f"internal: {type(exc).__name__}: {exc}")
        return run

    def _on_obs(self, rid: str, sample: Any) -> None:
        """Zenoh thread: one sample on ``rid``'s observation key (the subscription says whose)."""
        try:
            self._admit(rid, sample)
        except Exception as exc:  # noqa: BLE001 - a message never raises into Zenoh's thread
            self._reject(rid, f"internal: {type(exc).__name__}: {exc}")

    def _admit(self, rid: str, sample: Any) -> None:
        gate = self.gates.get(rid)
        if gate is None:
            return  # no longer this satellite's robot
        obs, why = admit(gate, rid, sample.payload, P.Observation, "observations")
        if why:
            self._reject(rid, why)
            return
        assert isinstance(obs, P.Observation)
        now = time.time_ns()
        with self.lock:
            spec, cfg = self.robots.get(rid), self.config
            if spec is None or cfg is None:
                return
            problem = _check_observation(obs, rid, spec) \
                or timestamp_problem(obs.t_ns, now, cfg.max_skew_s, cfg.max_age_s) \
                or seq_problem(obs.seq, obs.epoch, obs.t_ns, OBS_RATE_FACTOR * float(spec.get("obs_hz", 10.0)), cfg.max_skew_s)
            last = self.latest.get(rid)
            if problem is None and last is not None and (last.epoch, last.seq) == (obs.epoch, obs.seq):
                problem = f"duplicate: seq {obs.seq} again"
            if problem is None:
                self.received_ns[rid] = now
                self.latest[rid] = obs
                self.pending.add(rid)
                self._fresh.set()
        if problem is not None:
            self._reject(rid, problem)

    def _on_published(self, sample: Any) -> None:
        """Zenoh thread: a model announcement (only the host's identity may put one: the router's rules)."""
        with self.lock:
            self.announcements += 1
        try:
            msg = P.decode(payload_bytes(sample.payload), P.ModelPublished)
        except P.ProtocolError as exc:
            self._reject("models", f"malformed announcement: {exc}")
            return
        assert isinstance(msg, P.ModelPublished)
        cfg = self.config
        if cfg is None or cfg.model.get("kind") != "vista" or not cfg.model.get("follow_published", True):
            return
        if cfg.model.get("name") not in (None, msg.name):
            return
        threading.Thread(target=self._reload, args=(msg,), daemon=True).start()

    def _reload(self, msg: P.ModelPublished) -> None:
        cfg = self.config
        assert cfg is not None
        model = {**cfg.model, "checkpoint": msg.path, "version": f"{msg.name}@v{msg.version:04d}"}
        try:
            policy = build_policy(model)
        except Exception as exc:
            log.error("satellite %s: could not load published %s v%d: %s", self.id, msg.name, msg.version, exc)
            return
        with self.lock:
            self.policy = policy
            self.config = dataclasses.replace(cfg, model=model)
            self.reloads += 1
        log.info("satellite %s: now serving %s", self.id, policy.version)

    # --- inference loop ------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        with self.lock:
            lat = np.array(self.latency_ms) if self.latency_ms else None
            sizes = dict(self.batch_sizes)
            return {"robots": sorted(self.robots), "generation": self.config.generation if self.config else None,
                    "model_version": self.policy.version if self.policy else None, "batch_sizes": {str(k): v for k, v in sizes.items()},
                    "mean_batch": float(sum(k * v for k, v in sizes.items()) / max(1, sum(sizes.values()))),
                    "inference_ms_p50": float(np.percentile(lat, 50)) if lat is not None else None,
                    "inference_ms_p99": float(np.percentile(lat, 99)) if lat is not None else None,
                    "chunks_sent": self.chunks_sent, "rejected_observations": self.rejected_obs,
                    "rejected_by_robot": {r: dict(c) for r, c in self.rejected_by_robot.items()},
                    "infer_errors": self.infer_errors, "reloads": self.reloads, "announcements": self.announcements}

    def step(self) -> int:
        """One batch (0 when nothing new arrived); returns its size."""
        with self.lock:
            policy, cfg = self.policy, self.config
            fresh = [self.latest[rid] for rid in self.pending if rid in self.latest]
            fresh = sorted(fresh, key=lambda o: o.t_ns)[: cfg.max_batch if cfg else 1]
            for o in fresh:
                self.pending.discard(o.robot_id)
            received = {o.robot_id: self.received_ns.get(o.robot_id, 0) for o in fresh}
            rates = {rid: float(r.get("control_hz", 20.0)) for rid, r in self.robots.items()}
        if not fresh or policy is None:
            return 0
        dts = [1.0 / rates.get(o.robot_id, 20.0) for o in fresh]
        t0 = time.perf_counter()
        try:
            chunks = policy.infer(fresh, dts)
        except Exception as exc:  # noqa: BLE001 - one bad batch never takes the satellite down
            with self.lock:
                self.infer_errors += 1
                first = self.infer_errors == 1
            (log.error if first else log.debug)("satellite %s: inference failed on %s: %s: %s", self.id,
                                                ", ".join(o.robot_id for o in fresh), type(exc).__name__, exc)
            return len(fresh)
        ms = (time.perf_counter() - t0) * 1000
        for o, dt, (poses, grip) in zip(fresh, dts, chunks):
            msg = P.ActionChunk(o.robot_id, o.seq, o.t_ns, dt, poses, grip, policy.version, self.id, ms,
                                received[o.robot_id], time.time_ns())
            pub = self._pubs.get(o.robot_id)
            if pub is not None:
                pub.put(P.encode(msg))
                self.chunks_sent += 1
        with self.lock:
            self.batch_sizes[len(fresh)] += 1
            self.latency_ms.append(ms)
        return len(fresh)

    def run(self, stop: threading.Event) -> None:
        next_health = 0.0
        while not stop.is_set():
            n = self.step()
            now = time.perf_counter()
            if now >= next_health:
                self._pub_health.put(P.encode(P.Health(self.id, "satellite", time.time_ns(), self.status())))
                next_health = now + self.health_period_s
            if n == 0:  # sleep until an observation arrives or the next health message is due
                self._fresh.wait(max(0.0, min(self.health_period_s, next_health - time.perf_counter())))
                self._fresh.clear()

    def close(self) -> None:
        self._config_queue.put(None)
        for h in [self._cfg_q, self._models, self._token, self._pub_health, *self.subs.values(), *self._pubs.values()]:
            try:
                h.undeclare()
            except Exception:
                pass


def _check_observation(obs: P.Observation, rid: str, spec: dict[str, Any]) -> str | None:
    """Why ``obs`` may not reach the policy of robot ``rid`` (None when it may)."""
    if obs.robot_id != rid:
        return f"robot_id: {obs.robot_id!r} on {rid}'s key"
    dim = spec.get("state_dim")
    if dim is not None and obs.state.shape != (int(dim),):
        return f"state shape: {tuple(obs.state.shape)}, {rid} ({spec.get('embodiment')}) has ({int(dim)},)"
    if len(obs.images) > MAX_CAMERAS:
        return f"images: {len(obs.images)} cameras (at most {MAX_CAMERAS})"
    size = spec.get("image_size")
    for cam, img in obs.images.items():
        if size is not None and img.shape != (int(size), int(size), 3):
            return f"image shape: {cam!r} is {tuple(img.shape)}, {rid} sends ({int(size)}, {int(size)}, 3)"
    return None
