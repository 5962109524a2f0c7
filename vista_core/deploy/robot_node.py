"""The robot side of the service: observations out, a command queryable in, a bounded queue.

A robot integrates by implementing :class:`CartesianRobot` (read its TCP poses, gripper widths and
camera images; take one control tick towards a Cartesian target); :class:`RobotNode` does the rest:

* publishes an :class:`~vista_core.deploy.protocol.Observation` on ``vista/robots/<id>/obs`` at
  ``obs_hz`` (state = per arm xyz, quaternion xyzw, gripper; one image per camera);
* serves ``vista/robots/<id>/cmd``: each query carries one :class:`Command`; it is decoded and
  validated (a malformed one is rejected with the reason, logged and counted), safety-clamped
  (:mod:`vista_core.deploy.safety`) against the previous target, and queued; the reply
  (:class:`CommandReply`) is sent only once the target is in the queue, with the queue length;
* runs the control loop at ``control_hz``: each tick pops the next command, drops (and counts)
  any whose time is more than ``stale_s`` in the past, so no stale target is ever executed, and
  holds the last target when the queue is empty (an underrun);
* publishes :class:`Health` with its counters on ``vista/health/robots/<id>`` and declares the
  liveliness token ``vista/alive/robots/<id>``.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from vista_core.deploy import protocol as P
from vista_core.deploy.config import SafetyConfig
from vista_core.deploy.safety import clamp_target
from vista_core.deploy.session import payload_bytes

log = logging.getLogger("vista.deploy.robot")


@dataclass
class RobotReading:
    poses: np.ndarray                      # (A, 7) TCP xyz (m) + quaternion xyzw, robot task frame
    gripper: np.ndarray                    # (A,) width (m)
    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> uint8 (H, W, 3)


class CartesianRobot(Protocol):
    """What a robot implements to join the service."""

    arms: list[str]

    def read(self, with_images: bool = True) -> RobotReading: ...

    def step(self, poses: np.ndarray, gripper: np.ndarray) -> None: ...


class EchoRobot:
    """A robot that reaches every target at once (no dynamics): the reference implementation of
    :class:`CartesianRobot`, used by the latency benchmark and tests."""

    def __init__(self, arms: list[str], home: np.ndarray | None = None, image_size: int = 16):
        self.arms = arms
        self.poses = home.copy() if home is not None else np.tile([0.4, 0.0, 0.4, 0, 0, 0, 1.0], (len(arms), 1))
        for i in range(len(arms)):
            self.poses[i, 1] += 0.2 * (1 if i == 0 else -1) if len(arms) > 1 else 0.0
        self.gripper = np.full(len(arms), 0.04)
        self.image = np.full((image_size, image_size, 3), 128, np.uint8)
        self.steps = 0

    def read(self, with_images: bool = True) -> RobotReading:
        imgs = {f"{a}_wrist": self.image for a in self.arms} if with_images else {}
        return RobotReading(self.poses.copy(), self.gripper.copy(), imgs)

    def step(self, poses: np.ndarray, gripper: np.ndarray) -> None:
        self.poses, self.gripper = poses.copy(), gripper.copy()
        self.steps += 1


def state_vector(r: RobotReading) -> np.ndarray:
    """(A, 7) poses + (A,) gripper -> the UMI state layout (8 A,): per arm xyz, qxyzw, gripper."""
    return np.concatenate([np.concatenate([r.poses[a], [r.gripper[a]]]) for a in range(r.poses.shape[0])]).astype(np.float64)


class RobotNode:
    def __init__(self, session: Any, robot: CartesianRobot, robot_id: str, *, control_hz: float, obs_hz: float,
                 safety: SafetyConfig, stale_s: float = 0.25, queue_max: int = 8, task: str = "", embodiment: str = "",
                 health_period_s: float = 0.25):
        self.session, self.robot, self.id = session, robot, P.check_id(robot_id, "robot_id")
        self.control_hz, self.obs_hz, self.safety = control_hz, obs_hz, safety
        self.stale_ns, self.queue_max, self.task, self.embodiment = int(stale_s * 1e9), queue_max, task, embodiment
        self.health_period_s = health_period_s
        self.queue: collections.deque[P.Command] = collections.deque()
        self.lock = threading.Lock()
        reading = robot.read(with_images=False)
        self.current = (reading.poses.copy(), reading.gripper.copy())
        self.last_queued = self.current
        self.counters: dict[str, Any] = {"received": 0, "accepted": 0, "rejected": 0, "malformed": 0, "clamped": 0,
                                         "executed": 0, "stale_dropped": 0, "underruns": 0, "queue_max": 0, "observations": 0,
                                         "max_executed_lateness_ms": 0.0}
        self.reject_reasons: collections.Counter = collections.Counter()
        self.latency_ms: collections.deque[float] = collections.deque(maxlen=2000)
        self._last_source = 0
        self.model_version = ""
        self.tick_times: collections.deque[float] = collections.deque(maxlen=200)
        self._seq = 0
        self.epoch = time.time_ns()  # this process's start: satellites restart their seq check on a new one
        self._pub_obs = session.declare_publisher(P.key_obs(self.id))
        self._pub_health = session.declare_publisher(P.key_health("robots", self.id))
        self._queryable = session.declare_queryable(P.key_cmd(self.id), self._on_command)
        self._token = session.liveliness().declare_token(P.key_alive("robots", self.id))

    # --- command queryable (Zenoh thread) --------------------------------------------------------
    def _reject(self, query: Any, reason: str, malformed: bool = False) -> None:
        with self.lock:
            self.counters["rejected"] += 1
            self.counters["malformed"] += int(malformed)
            self.reject_reasons[reason.split(":")[0]] += 1
            qlen = len(self.queue)
        (log.warning if self.reject_reasons[reason.split(":")[0]] == 1 else log.debug)(
            "robot %s rejected a command: %s", self.id, reason)
        query.reply(query.key_expr, P.encode(P.CommandReply(accepted=False, reason=reason, queue_len=qlen)))

    def _on_command(self, query: Any) -> None:
        """Zenoh thread: one command query (only the host's identity may send one: the router's rules)."""
        try:
            self._take_command(query)
        except Exception as exc:  # noqa: BLE001 - never raise into Zenoh's thread
            log.warning("robot %s: command handling failed: %s: %s", self.id, type(exc).__name__, exc)

    def _take_command(self, query: Any) -> None:
        with self.lock:
            self.counters["received"] += 1
        try:
            cmd = P.decode(payload_bytes(query.payload), P.Command)
        except P.ProtocolError as exc:
            self._reject(query, f"malformed: {exc}", malformed=True)
            return
        assert isinstance(cmd, P.Command)
        if cmd.robot_id != self.id:
            self._reject(query, f"wrong_robot: command for {cmd.robot_id!r} sent to {self.id!r}")
            return
        if cmd.poses.shape[0] != len(self.robot.arms):
            self._reject(query, f"wrong_arms: {cmd.poses.shape[0]} arm targets for a {len(self.robot.arms)}-arm robot")
            return
        with self.lock:
            if len(self.queue) >= self.queue_max:
                qlen = len(self.queue)
                self.counters["rejected"] += 1
                self.reject_reasons["queue_full"] += 1
                query.reply(query.key_expr, P.encode(P.CommandReply(accepted=False, reason="queue_full", queue_len=qlen)))
                return
            poses, grip, clamped = clamp_target(cmd.poses, cmd.gripper, self.last_queued[0], self.safety)
            cmd = P.Command(cmd.robot_id, cmd.seq, cmd.t_ns, poses, grip, cmd.model_version, cmd.source_t_ns)
            self.queue.append(cmd)
            self.last_queued = (poses, grip)
            self.counters["accepted"] += 1
            self.counters["clamped"] += int(clamped)
            self.counters["queue_max"] = max(self.counters["queue_max"], len(self.queue))
            if cmd.source_t_ns and cmd.source_t_ns != self._last_source:
                self._last_source = cmd.source_t_ns
                self.latency_ms.append((time.time_ns() - cmd.source_t_ns) / 1e6)
            qlen = len(self.queue)
        query.reply(query.key_expr, P.encode(P.CommandReply(accepted=True, queue_len=qlen, clamped=clamped)))

    # --- control loop --------------------------------------------------------------------------
    def _next_command(self, now_ns: int) -> P.Command | None:
        with self.lock:
            while self.queue:
                cmd = self.queue.popleft()
                if cmd.t_ns < now_ns - self.stale_ns:
                    self.counters["stale_dropped"] += 1
                    continue
                late_ms = (now_ns - cmd.t_ns) / 1e6
                self.counters["max_executed_lateness_ms"] = max(self.counters["max_executed_lateness_ms"], late_ms)
                return cmd
            if not self.queue:
                self.last_queued = self.current
        return None

    def status(self) -> dict[str, Any]:
        with self.lock:
            c = dict(self.counters)
            c["queue_len"] = len(self.queue)
            c["reject_reasons"] = dict(self.reject_reasons)
            lat = np.array(self.latency_ms) if self.latency_ms else None
        ticks = np.array(self.tick_times)
        c["control_hz"] = float((len(ticks) - 1) / (ticks[-1] - ticks[0])) if len(ticks) > 2 and ticks[-1] > ticks[0] else 0.0
        c["latency_ms_p50"] = float(np.percentile(lat, 50)) if lat is not None else None
        c["latency_ms_p99"] = float(np.percentile(lat, 99)) if lat is not None else None
        c["model_version"] = self.model_version
        c["embodiment"] = self.embodiment
        return c

    def run(self, stop: threading.Event) -> None:
        period = 1.0 / self.control_hz
        obs_every = max(1, int(round(self.control_hz / self.obs_hz)))
        health_every = max(1, int(round(self.control_hz * self.health_period_s)))
        tick = 0
        t_next = time.perf_counter()
        while not stop.is_set():
            now_ns = time.time_ns()
            cmd = self._next_command(now_ns)
            if cmd is not None:
                target = (cmd.poses, cmd.gripper)
                with self.lock:
                    self.counters["executed"] += 1
                self.model_version = cmd.model_version
            else:
                target = self.current
                with self.lock:
                    self.counters["underruns"] += 1
            self.robot.step(*target)
            self.current = (np.array(target[0]), np.array(target[1]))
            self.tick_times.append(time.perf_counter())
            if tick % obs_every == 0:
                self.publish_observation()
            if tick % health_every == 0:
                self._pub_health.put(P.encode(P.Health(self.id, "robot", time.time_ns(), self.status())))
            tick += 1
            t_next += period
            delay = t_next - time.perf_counter()
            if delay > 0:
                stop.wait(delay)
            else:
                t_next = time.perf_counter()  # overran: do not try to catch up with a burst

    def publish_observation(self) -> None:
        r = self.robot.read(with_images=True)
        self._seq += 1
        msg = P.Observation(self.id, self._seq, time.time_ns(), state_vector(r), r.images, self.task, self.embodiment, self.epoch)
        self._pub_obs.put(P.encode(msg))
        with self.lock:
            self.counters["observations"] += 1

    def close(self) -> None:
        for h in (self._queryable, self._pub_obs, self._pub_health, self._token):
            try:
                h.undeclare()
            except Exception:  # the session may already be closed
                pass
