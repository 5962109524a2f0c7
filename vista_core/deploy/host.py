"""The host: the Zenoh router, satellite orchestration, and the ensembling-and-routing node.

* **Router**: a Zenoh router on ``listen`` (loopback by default) with user/password
  authentication and access control (:mod:`vista_core.deploy.session`); the host's own logic
  runs in a client session as the host user, the only one allowed to command robots.
* **Orchestration**: satellites announce themselves with liveliness tokens and health messages;
  only the configured satellites count, and only through their own keys (which the router lets
  only each satellite's user speak on), so a node cannot stand up as a satellite it is not.
  Robots are spread over the live satellites (sorted ids, least-loaded first, keeping every robot
  whose satellite lives where it is); each changed satellite gets its JSON configuration by query.
  A satellite whose token disappears (process gone) or whose health is silent for
  ``health_timeout_s`` is dead: its robots go to the others at once, and the time until each of
  them gets a chunk from its new satellite is recorded (``reassignments``).
* **Ensembling and routing**: a chunk counts only if it arrived on the key of the satellite the
  robot is assigned to (``vista/satellites/<s>/chunks/<robot>``: the sender is authenticated by
  the router, not named by a field inside the message); any other is counted as rejected. One
  loop per robot at the robot's control rate. Each tick it fuses
  the robot's chunks from its assigned satellite for ``t = now + lead_s``
  (:class:`~vista_core.deploy.ensemble.TemporalEnsembler`) and calls the robot's command
  queryable synchronously — the next command is sent only after the reply says this one is in
  the robot's queue; while the reply reports more than ``queue_target`` queued targets the loop
  skips a tick, so queues never grow. Counters per robot: sent, accepted, rejected (with
  reasons), late (reply after the command's time), no_chunk (nothing fresh to send), timeouts.
* ``vista/host/status`` answers a JSON snapshot (``vista deploy status``).
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from pathlib import Path
from typing import Any


from vista_core.deploy import protocol as P
from vista_core.deploy.admission import RateLimiter, admit, timestamp_problem
from vista_core.deploy.config import DeployConfig
from vista_core.deploy.ensemble import Chunk, TemporalEnsembler
from vista_core.deploy.session import open_client, open_router, payload_bytes

log = logging.getLogger("vista.deploy.host")
CONFIG_RETRY_S = 5.0  # a satellite that refused its configuration is asked again after this
STATUS_RATE_HZ, STATUS_BURST = 20.0, 40  # status queries answered per second (more get an error at once)
STATUS_CACHE_S = 0.1  # a status snapshot is rebuilt at most this often
HEALTH_RATE_FACTOR = 4.0  # a node's health key may deliver this many times its health rate


class RobotLink:
    """Host-side state of one robot."""

    def __init__(self, cfg, ensemble):
        self.cfg = cfg
        self.ensembler = TemporalEnsembler(ensemble.mode, ensemble.m)
        self.lock = threading.Lock()
        self.satellite: str | None = None
        self.counters: dict[str, int] = collections.Counter()
        self.reject_reasons: collections.Counter = collections.Counter()
        self.chunk_reject_reasons: collections.Counter = collections.Counter()
        self.chunk_gate = RateLimiter(2.0 * cfg.obs_hz, 5)  # per sending satellite
        self.model_version = ""
        self.send_times: collections.deque[float] = collections.deque(maxlen=200)
        self.health: dict[str, Any] = {}
        self.seq = 0
        self.queue_len = 0
        self.queue_len_max = 0
        self.awaiting_since: float | None = None  # set on reassignment: time of the satellite's death
        self.stages: dict[int, tuple[float, ...]] = {}  # obs time -> its chunk's stage times (ns)
        self.reported_source = 0
        self.breakdown: collections.deque[tuple[float, ...]] = collections.deque(maxlen=500)


#: the stages of observation -> queued command (ms), as :meth:`Host.status` reports them
STAGES = ("obs_to_satellite", "satellite_wait", "inference", "chunk_to_host", "host_wait_for_tick", "command_to_queued", "total")


class Host:
    def __init__(self, cfg: DeployConfig, workdir: str | Path | None = None, router: bool = True,
                 arms: dict[str, int] | None = None):
        """``arms``: robot id -> its embodiment's arm count (an observation's state has 8 values
        per arm; default 2, every shipped robot's)."""
        self.cfg = cfg
        security = cfg.security_model()
        self.router = open_router(cfg.listen, security, Path(workdir) if workdir else cfg.runtime_dir(),
                                  cfg.router_extra()) if router else None
        self.session = open_client(cfg.connect, security.credentials(security.host_user), cfg.client_extra())
        self.model = cfg.policy_config()
        self.lock = threading.RLock()
        self.links = {r.id: RobotLink(r, cfg.ensemble) for r in cfg.robots}
        self.known_satellites = {s.id for s in cfg.satellites}
        self.state_dims = {r.id: 8 * (arms or {}).get(r.id, 2) for r in cfg.robots}
        self.alive: dict[str, float] = {}          # satellite -> last health time (monotonic)
        self.tokens: set[str] = set()
        self.sat_status: dict[str, dict[str, Any]] = {}
        self.assignment: dict[str, list[str]] = {}
        self.generation = 0
        self.reassignments: list[dict[str, Any]] = []
        self.config_errors: list[str] = []
        self._retry_at: dict[str, float] = {}
        self.health_gate = RateLimiter(HEALTH_RATE_FACTOR / cfg.timing.health_period_s, 5)  # per node
        self.status_gate = RateLimiter(STATUS_RATE_HZ, STATUS_BURST)
        self.status_refused = 0
        self.malformed: collections.Counter = collections.Counter()  # what -> messages refused
        self._status_cache: tuple[float, bytes] = (0.0, b"")
        self._stop = threading.Event()
        self._dispatch = threading.Event()
        # exact keys of the configured nodes: the router tells each node's publishers about these
        # subscriptions only where the node's own rules include them (see session.GRANTS)
        chunks = _guarded(self._on_chunk, self.malformed, "chunk")
        health = _guarded(self._on_health, self.malformed, "health")
        self._subs = [
            *(self.session.declare_subscriber(P.key_chunk(s.id, "*"), chunks) for s in cfg.satellites),
            *(self.session.declare_subscriber(P.key_health("satellites", s.id), health) for s in cfg.satellites),
            *(self.session.declare_subscriber(P.key_health("robots", r.id), health) for r in cfg.robots),
            self.session.liveliness().declare_subscriber(P.KEY_ALIVE_SATELLITES, _guarded(self._on_alive, self.malformed, "alive"),
                                                         history=True),
            self.session.declare_queryable(P.KEY_STATUS, _guarded(self._on_status, self.malformed, "status query")),
        ]
        self.started = time.time()
        self._t0 = time.monotonic()

    # --- satellites ----------------------------------------------------------------------------
    def _on_alive(self, sample: Any) -> None:
        sid = str(sample.key_expr).rsplit("/", 1)[-1]
        if sid not in self.known_satellites:
            return  # not a satellite of this deployment
        with self.lock:
            if str(sample.kind).endswith("PUT"):
                self.tokens.add(sid)  # alive once its health arrives too (see _on_health)
            else:
                self.tokens.discard(sid)
                self._mark_dead(sid, "liveliness token gone")
        self._dispatch.set()

    def _on_health(self, sample: Any) -> None:
        kind, _, node = str(sample.key_expr).removeprefix("vista/health/").partition("/")
        if not self.health_gate.allow(f"{kind}/{node}"):
            self.malformed["health: rate limit"] += 1
            return
        try:
            h = P.decode(payload_bytes(sample.payload), P.Health)
        except P.ProtocolError as exc:
            self._refuse("health", str(exc))
            return
        assert isinstance(h, P.Health)
        if node != h.node_id:
            self._refuse("health", f"for {h.node_id!r} on {node!r}'s key")
            return  # a health message speaks for the node whose key it is on, no other
        with self.lock:
            if h.kind == "satellite" and kind == "satellites":
                if h.node_id in self.tokens and h.node_id in self.known_satellites:
                    new = h.node_id not in self.alive
                    self.alive[h.node_id] = time.monotonic()
                    self.sat_status[h.node_id] = h.status
                    if new:
                        self._dispatch.set()
            elif h.kind == "robot" and kind == "robots" and h.node_id in self.links:
                self.links[h.node_id].health = h.status

    def _mark_dead(self, sid: str, why: str) -> None:
        if sid not in self.alive and sid not in self.assignment:
            return
        self.alive.pop(sid, None)
        orphans = self.assignment.pop(sid, [])
        now = time.monotonic()
        for rid in orphans:
            link = self.links[rid]
            with link.lock:
                link.satellite = None
                link.ensembler.clear()
                link.awaiting_since = now
        if orphans:
            log.warning("host: satellite %s is dead (%s); reassigning %s", sid, why, ", ".join(orphans))
            self.reassignments.append({"satellite": sid, "reason": why, "robots": orphans, "detected_unix": time.time(),
                                       "recovery_s": {}})
        self._dispatch.set()

    def _plan(self) -> dict[str, list[str]]:
        """New assignment: keep robots on live satellites, give the rest to the least loaded."""
        live = sorted(s for s in self.alive if s in self.tokens)
        plan = {s: [r for r in self.assignment.get(s, []) if r in self.links] for s in live}
        placed = {r for rs in plan.values() for r in rs}
        for rid in sorted(self.links):
            if rid not in placed and live:
                target = min(live, key=lambda s: (len(plan[s]), s))
                plan[target].append(rid)
        while live:  # a satellite that joined later takes over robots until loads differ by <= 1
            most = max(live, key=lambda s: (len(plan[s]), s))
            least = min(live, key=lambda s: (len(plan[s]), s))
            if len(plan[most]) - len(plan[least]) <= 1:
                break
            plan[least].append(plan[most].pop())
        return plan

    def _startup_done(self, now: float) -> bool:
        """Wait (at most ``startup_wait_s``) for every configured satellite before the first assignment."""
        if self.generation > 0:
            return True
        expected = {s.id for s in self.cfg.satellites}
        return expected <= set(self.alive) or (bool(self.alive) and now - self._t0 > self.cfg.timing.startup_wait_s)

    def _dispatch_loop(self) -> None:
        while not self._stop.is_set():
            self._dispatch.wait(0.1)
            self._dispatch.clear()
            now = time.monotonic()
            with self.lock:
                for sid, seen in list(self.alive.items()):
                    if now - seen > self.cfg.timing.health_timeout_s:
                        self._mark_dead(sid, f"no health for {now - seen:.2f} s")
                plan = self._plan()
                if not self._startup_done(now):
                    continue
                changed = {s: rs for s, rs in plan.items() if sorted(rs) != sorted(self.assignment.get(s, [])) or s not in self.assignment}
            # satellites that gain robots first: a moved robot is served by its new satellite before
            # the old one lets it go
            for sid in sorted(changed, key=lambda s: len(self.assignment.get(s, [])) - len(changed[s])):
                if now >= self._retry_at.get(sid, 0.0):
                    self._configure(sid, changed[sid])

    def _configure(self, sid: str, rids: list[str]) -> None:
        with self.lock:
            self.generation += 1
            gen = self.generation
        robots = [{"robot_id": r, "embodiment": self.links[r].cfg.embodiment, "control_hz": self.links[r].cfg.control_hz,
                   "obs_hz": self.links[r].cfg.obs_hz, "task": self.links[r].cfg.task, "state_dim": self.state_dims[r],
                   "image_size": self.links[r].cfg.image_size}
                  for r in rids]
        t = self.cfg.timing
        cfg = P.SatelliteConfig(sid, gen, robots, self.model, self.cfg.max_batch, t.max_clock_skew_s, t.max_chunk_age_s)
        ack = None
        for reply in self.session.get(P.key_config(sid), payload=cfg.to_json(), timeout=60.0):
            if reply.ok is not None:
                ack = json.loads(payload_bytes(reply.ok.payload))
                break  # one satellite answers: do not wait for the query's finalization
        if self._stop.is_set():
            return  # shutting down: satellites stopping now are not failing
        if not ack or not ack.get("ok"):
            msg = f"satellite {sid}: configuration not acknowledged ({ack.get('error') if ack else 'no reply'})"
            log.error("host: %s; retrying in %.0f s", msg, CONFIG_RETRY_S)
            self.config_errors.append(msg)
            self._retry_at[sid] = time.monotonic() + CONFIG_RETRY_S
            return
        self._retry_at.pop(sid, None)
        with self.lock:
            if sid not in self.alive:
                return
            self.assignment[sid] = list(rids)
            for r in rids:
                link = self.links[r]
                with link.lock:
                    if link.satellite != sid:
                        link.ensembler.clear()
                    link.satellite = sid
        log.info("host: %s serves %s (generation %d, %s)", sid, ", ".join(rids) or "nothing", gen, ack.get("model_version"))

    # --- chunks and commands -------------------------------------------------------------------
    def _reject_chunk(self, link: RobotLink, reason: str) -> None:
        with link.lock:
            link.counters["chunks_rejected"] += 1
            link.chunk_reject_reasons[reason.split(":")[0]] += 1
            first = link.chunk_reject_reasons[reason.split(":")[0]] == 1
        (log.warning if first else log.debug)("host: chunk for %s rejected: %s", link.cfg.id, reason)

    def _on_chunk(self, sample: Any) -> None:
        ids = P.chunk_key_ids(sample.key_expr)
        link = self.links.get(ids[1]) if ids else None
        if link is None:
            return
        sender = ids[0]  # authenticated: only that satellite's user may put on its keys
        if sender != link.satellite:
            self._reject_chunk(link, f"not its satellite: from {sender!r}")
            return
        ch, why = admit(link.chunk_gate, sender, sample.payload, P.ActionChunk, "chunks")
        if why:
            self._reject_chunk(link, why)
            return
        assert isinstance(ch, P.ActionChunk)
        t = self.cfg.timing
        problem = timestamp_problem(ch.t_start_ns, time.time_ns(), t.max_clock_skew_s, t.max_chunk_age_s)
        if ch.robot_id != ids[1]:
            problem = f"robot_id: {ch.robot_id!r} on {ids[1]}'s key"
        if problem:
            self._reject_chunk(link, problem)
            return
        with link.lock:
            if sender != link.satellite:
                link.counters["chunks_rejected"] += 1
                return
            link.ensembler.add(Chunk(ch.t_start_ns, ch.dt_s, ch.poses, ch.gripper, ch.model_version))
            link.counters["chunks"] += 1
            if ch.obs_received_ns and ch.published_ns:
                link.stages[ch.t_start_ns] = (ch.t_start_ns, ch.obs_received_ns, ch.inference_ms, ch.published_ns, time.time_ns())
                while len(link.stages) > 16:
                    link.stages.pop(next(iter(link.stages)))
            if link.awaiting_since is not None:
                waited = time.monotonic() - link.awaiting_since
                link.awaiting_since = None
                for ev in reversed(self.reassignments):
                    if ch.robot_id in ev["robots"] and ch.robot_id not in ev["recovery_s"]:
                        ev["recovery_s"][ch.robot_id] = round(waited, 4)
                        break

    def _robot_loop(self, rid: str) -> None:
        link = self.links[rid]
        t = self.cfg.timing
        period = 1.0 / link.cfg.control_hz
        t_next = time.perf_counter()
        skip = False
        while not self._stop.is_set():
            t_cmd = time.time_ns() + int(t.lead_s * 1e9)
            with link.lock:
                target = link.ensembler.target_at(t_cmd)
            if target is None:
                link.counters["no_chunk"] += 1
            elif skip:
                skip = False
                link.counters["skipped_full_queue"] += 1
            else:
                link.seq += 1
                cmd = P.Command(rid, link.seq, t_cmd, target.poses, target.gripper, target.model_version, target.source_t_ns)
                reply = None
                sent_ns = time.time_ns()
                for r in self.session.get(P.key_cmd(rid), payload=P.encode(cmd), timeout=t.command_timeout_s):
                    if r.ok is not None:
                        reply = r.ok
                        break  # the robot's one reply: the command is in its queue
                if reply is not None and target.source_t_ns != link.reported_source:
                    self._record_stages(link, target.source_t_ns, sent_ns, time.time_ns())
                link.counters["sent"] += 1
                link.send_times.append(time.perf_counter())
                if reply is None:
                    link.counters["timeouts"] += 1
                else:
                    try:
                        rep = P.decode(payload_bytes(reply.payload), P.CommandReply)
                    except P.ProtocolError as exc:
                        link.counters["bad_replies"] += 1
                        log.warning("host: reply of %s rejected: %s", rid, exc)
                    else:
                        assert isinstance(rep, P.CommandReply)
                        if rep.accepted:
                            link.counters["accepted"] += 1
                            link.model_version = target.model_version
                        else:
                            link.counters["rejected"] += 1
                            link.reject_reasons[rep.reason.split(":")[0]] += 1
                        link.queue_len = rep.queue_len
                        link.queue_len_max = max(link.queue_len_max, rep.queue_len)
                        skip = rep.queue_len > t.queue_target
                        if time.time_ns() > t_cmd:
                            link.counters["late"] += 1
            t_next += period
            delay = t_next - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                t_next = time.perf_counter()

    def _record_stages(self, link: RobotLink, source_t_ns: int, sent_ns: int, replied_ns: int) -> None:
        """The latency of the first command made from a new chunk, stage by stage (ms)."""
        link.reported_source = source_t_ns
        with link.lock:
            st = link.stages.pop(source_t_ns, None)
        if st is None:
            return
        obs_t, recv, infer_ms, published, host_recv = st
        ms = 1e-6
        link.breakdown.append(((recv - obs_t) * ms, (published - recv) * ms - infer_ms, infer_ms, (host_recv - published) * ms,
                               (sent_ns - host_recv) * ms, (replied_ns - sent_ns) * ms, (replied_ns - obs_t) * ms))

    @staticmethod
    def _percentiles(rows: list[tuple[float, ...]]) -> dict[str, dict[str, float]] | None:
        if not rows:
            return None
        import numpy as np

        a = np.asarray(rows)
        return {name: {"p50": round(float(np.percentile(a[:, i], 50)), 3), "p99": round(float(np.percentile(a[:, i], 99)), 3)}
                for i, name in enumerate(STAGES)}

    # --- status --------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        robots = {}
        for rid, link in self.links.items():
            with link.lock:
                st = link.send_times
                hz = (len(st) - 1) / (st[-1] - st[0]) if len(st) > 2 and st[-1] > st[0] else 0.0
                c = link.counters
                robots[rid] = {"embodiment": link.cfg.embodiment, "satellite": link.satellite, "commands_sent": c["sent"],
                               "commands_accepted": c["accepted"], "commands_rejected": c["rejected"], "commands_late": c["late"],
                               "command_timeouts": c["timeouts"], "ticks_without_chunk": c["no_chunk"],
                               "ticks_skipped_full_queue": c["skipped_full_queue"], "chunks": c["chunks"],
                               "chunks_rejected": c["chunks_rejected"], "chunk_reject_reasons": dict(link.chunk_reject_reasons),
                               "reject_reasons": dict(link.reject_reasons), "control_hz": round(hz, 2),
                               "control_hz_target": link.cfg.control_hz, "model_version": link.model_version,
                               "queue_len": link.queue_len, "queue_len_max": link.queue_len_max, "robot": link.health,
                               "latency_breakdown_ms": self._percentiles(list(link.breakdown))}
        with self.lock:
            sats = {s: {"alive": s in self.alive, "assigned": self.assignment.get(s, []), **self.sat_status.get(s, {})}
                    for s in sorted(set(self.sat_status) | set(self.alive) | set(self.assignment))}
            every = [row for link in self.links.values() for row in list(link.breakdown)]
            return {"uptime_s": round(time.time() - self.started, 2), "robots": robots, "satellites": sats,
                    "refused": {**dict(self.malformed), "status: rate limit": self.status_refused},
                    "latency_breakdown_ms": self._percentiles(every),
                    "reassignments": list(self.reassignments), "config_errors": list(self.config_errors),
                    "generation": self.generation}

    def _refuse(self, what: str, reason: str) -> None:
        key = f"{what}: {reason.split(':')[0]}"
        self.malformed[key] += 1
        (log.warning if self.malformed[key] == 1 else log.debug)("host: %s refused: %s", what, reason)

    def _on_status(self, query: Any) -> None:
        """Zenoh thread: the status snapshot (rebuilt at most every ``STATUS_CACHE_S``); beyond
        ``STATUS_RATE_HZ`` a query gets an error at once, so a flood of them costs the routing loops nothing."""
        if not self.status_gate.allow("status"):
            self.status_refused += 1
            query.reply_err(b"rate limited: too many status queries")
            return
        now = time.monotonic()
        at, body = self._status_cache
        if now - at > STATUS_CACHE_S or not body:
            body = json.dumps(self.status(), default=str).encode()
            self._status_cache = (now, body)
        query.reply(query.key_expr, body)

    # --- life cycle ----------------------------------------------------------------------------
    def start(self) -> list[threading.Thread]:
        threads = [threading.Thread(target=self._dispatch_loop, name="dispatch", daemon=True)]
        threads += [threading.Thread(target=self._robot_loop, args=(rid,), name=f"route-{rid}", daemon=True) for rid in self.links]
        for th in threads:
            th.start()
        self._threads = threads
        return threads

    def stop(self) -> None:
        self._stop.set()
        for th in getattr(self, "_threads", []):
            th.join(timeout=2.0)
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self.session.close()
        if self.router is not None:
            self.router.close()


def _guarded(callback, counts: collections.Counter, what: str):
    """``callback`` for a Zenoh thread: an exception it raises is counted and logged in one line,
    never raised into Zenoh (whose handler would print a traceback)."""
    def run(arg: Any) -> None:
        try:
            callback(arg)
        except Exception as exc:  # noqa: BLE001
            counts[f"{what}: internal error"] += 1
            log.warning("host: %s failed: %s: %s", what, type(exc).__name__, exc)
    return run


def query_status(session: Any, timeout: float = 3.0) -> dict[str, Any]:
    refused = None
    for reply in session.get(P.KEY_STATUS, timeout=timeout):
        if reply.ok is not None:
            return json.loads(payload_bytes(reply.ok.payload))  # returning drops the rest
        if reply.err is not None:
            refused = payload_bytes(reply.err.payload).decode("utf-8", "replace")[:200]
    if refused:
        raise TimeoutError(f"the host refused the status query: {refused}")
    raise TimeoutError("no host answered vista/host/status within {:g} s (is `vista deploy up` running, and may this "
                       "identity read the status?)".format(timeout))

