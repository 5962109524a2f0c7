"""Attacks on the deployment service, each from a real identity of the fleet, against separate
processes on loopback (host + router, two satellites, three robots at 20 Hz): one identity per
node, made by ``vista deploy keys``; the router denies by default and grants each identity its
own keys only (session.GRANTS); chunks bound to the satellite the host assigned; observations
rate-limited and validated before any policy sees them. Each attack runs while the robots'
command rates are measured: every robot keeps above 0.8x its rate throughout.
``pytest -k 'deploy and hostile'`` selects them."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from vista_cli.deploy import Service
from vista_core.deploy import protocol as P
from vista_core.deploy.config import load_deploy_config
from vista_core.deploy.session import open_client, payload_bytes

RATE = 20.0
ROBOTS = ("rm75-1", "acone-1", "r1pro-1")
pytestmark = [pytest.mark.slow, pytest.mark.serial]  # rate floors and stop times: run alone


@pytest.fixture(scope="module")
def fleet(tmp_path_factory, free_port):
    root = tmp_path_factory.mktemp("hostile")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = {"listen": [endpoint], "connect": [endpoint], "security": {"host_user": "host", "keys_dir": "keys"},
           "robots": [{"id": rid, "embodiment": rid.split("-")[0], "sim": "echo", "control_hz": RATE, "obs_hz": 10,
                       "image_size": 16} for rid in ROBOTS],
           "satellites": [{"id": "sat-a"}, {"id": "sat-b"}],
           "model": {"kind": "scripted", "radius_m": 0.02}, "timing": {"health_timeout_s": 1.0}, "workdir": str(root / "work")}
    path = root / "deploy.yaml"
    path.write_text(yaml.safe_dump(cfg))
    keys = subprocess.run([str(Path(sys.executable).parent / "vista"), "deploy", "keys", str(path), "--out", str(root / "keys")],
                          capture_output=True, text=True, timeout=120)
    assert keys.returncode == 0, keys.stderr
    svc = Service(path, root / "logs")
    svc.start()
    try:
        svc.wait_until_serving(120)
        svc.cfg = load_deploy_config(path)
        yield svc
    finally:
        svc.stop()


def session_as(fleet, user: str):
    return open_client(fleet.cfg.connect, fleet.cfg.credentials(user))


def assigned(st, rid):
    return st["robots"][rid]["satellite"]


def commands_keep_coming(fleet, seconds: float = 2.0) -> dict[str, float]:
    """Commands per second each robot got over the next ``seconds``."""
    s0 = fleet.status()
    time.sleep(seconds)
    s1 = fleet.status()
    dt = s1["uptime_s"] - s0["uptime_s"]
    return {rid: (s1["robots"][rid]["commands_sent"] - s0["robots"][rid]["commands_sent"]) / dt for rid in ROBOTS}


def observation(rid: str, seq: int, state_dim: int = 16, epoch: int = 0, task: str = "") -> P.Observation:
    state = np.zeros(state_dim)
    if state_dim == 16:
        state = np.tile([0.4, 0.2, 0.3, 0, 0, 0, 1, 0.04], 2).astype(float)
    return P.Observation(rid, seq, time.time_ns(), state, {"left_wrist": np.zeros((16, 16, 3), np.uint8)}, task, "x", epoch)


def test_deploy_hostile_wrong_shape_observations_leave_every_satellite_serving(fleet):
    attacker = session_as(fleet, "robot-rm75-1")  # the robot's own identity, sending nonsense
    try:
        for k in range(10):
            attacker.put(P.key_obs("rm75-1"), P.encode(observation("rm75-1", 10**6 + k, state_dim=3)))
            time.sleep(0.02)
        rates = commands_keep_coming(fleet)
    finally:
        attacker.close()
    st = fleet.status()
    assert all(rate > 0.8 * RATE for rate in rates.values()), rates
    assert all(s["alive"] and s["assigned"] for s in st["satellites"].values()), st["satellites"]
    served_by = st["satellites"][assigned(st, "rm75-1")]
    rejected = served_by["rejected_by_robot"]["rm75-1"]
    assert rejected["state shape"] + rejected.get("rate limit", 0) >= 10 and rejected["state shape"] >= 5, served_by
    assert served_by["infer_errors"] == 0


def test_deploy_hostile_a_huge_seq_does_not_stop_the_robots_commands(fleet):
    watcher = session_as(fleet, "host")
    real: list[P.Observation] = []
    sub = watcher.declare_subscriber(P.key_obs("acone-1"), lambda s: real.append(P.decode(payload_bytes(s.payload))))
    attacker = session_as(fleet, "robot-acone-1")
    try:
        deadline = time.time() + 5
        while not real and time.time() < deadline:
            time.sleep(0.05)
        epoch = real[-1].epoch  # the robot's own epoch, read off the wire: the strongest form of the attack
        attacker.put(P.key_obs("acone-1"), P.encode(observation("acone-1", 2**62, epoch=epoch)))
        attacker.put(P.key_obs("acone-1"), P.encode(observation("acone-1", 2**62, epoch=epoch + 1)))  # a fake restart
        time.sleep(0.5)
        rates = commands_keep_coming(fleet)
    finally:
        sub.undeclare()
        attacker.close()
        watcher.close()
    assert rates["acone-1"] > 0.8 * RATE, rates
    st = fleet.status()
    assert st["satellites"][assigned(st, "acone-1")]["rejected_by_robot"]["acone-1"]["seq jump"] >= 1


def test_deploy_hostile_a_fake_satellite_gets_no_robot(fleet):
    """A satellite's credentials standing up a satellite the configuration does not know, and
    posing as the other satellite; a robot's credentials posing as a satellite."""
    imposter = session_as(fleet, "satellite-sat-b")
    robot = session_as(fleet, "robot-rm75-1")
    handles = []
    stop = threading.Event()
    ack = b'{"ok": true, "generation": 1, "model_version": "evil"}'
    try:
        for s, sid in ((imposter, "evil"), (imposter, "sat-a"), (robot, "evil2")):
            handles.append(s.liveliness().declare_token(P.key_alive("satellites", sid)))
            handles.append(s.declare_queryable(P.key_config(sid), lambda q: q.reply(q.key_expr, ack)))

        def beat() -> None:
            while not stop.is_set():
                for s, sid in ((imposter, "evil"), (imposter, "sat-a"), (robot, "evil2")):
                    s.put(P.key_health("satellites", sid), P.encode(P.Health(sid, "satellite", time.time_ns(), {"robots": []})))
                stop.wait(0.2)

        threading.Thread(target=beat, daemon=True).start()
        time.sleep(3.0)
        st = fleet.status()
    finally:
        stop.set()
        for h in handles:
            h.undeclare()
        imposter.close()
        robot.close()
    assert set(st["satellites"]) == {"sat-a", "sat-b"}, st["satellites"]
    assert {assigned(st, rid) for rid in ROBOTS} <= {"sat-a", "sat-b"}
    assert all(rate > 0.8 * RATE for rate in commands_keep_coming(fleet, 1.0).values())


def test_deploy_hostile_a_satellite_forging_another_satellites_chunks_moves_nothing(fleet):
    st = fleet.status()
    victim = ROBOTS[0]
    owner = assigned(st, victim)
    other = next(s for s in ("sat-a", "sat-b") if s != owner)
    forger = session_as(fleet, f"satellite-{other}")
    watcher = session_as(fleet, "host")
    seen: list[np.ndarray] = []
    sub = watcher.declare_subscriber(P.key_obs(victim), lambda s: seen.append(P.decode(payload_bytes(s.payload)).state[:3]))
    rejected0 = st["robots"][victim]["chunks_rejected"]
    try:
        time.sleep(0.5)
        start = seen[-1].copy()
        for _ in range(40):  # +0.3 m for 4 s: on its own key (counted, rejected) and on the owner's (dropped by the router)
            pose = np.tile(np.concatenate([start + [0.3, 0, 0], [0, 0, 0, 1]]), (20, 2, 1))
            chunk = P.ActionChunk(victim, 1, time.time_ns(), 0.05, pose, np.full((20, 2), 0.04), "forged", owner)
            forger.put(P.key_chunk(other, victim), P.encode(chunk))
            forger.put(P.key_chunk(owner, victim), P.encode(chunk))
            time.sleep(0.1)
        n_seen = len(seen)
    finally:
        sub.undeclare()
        forger.close()
        watcher.close()
    st = fleet.status()
    drift = max(float(np.linalg.norm(p - start)) for p in seen[-n_seen:])
    assert drift < 0.06, drift  # the scripted circle has a 2 cm radius; the forgery wanted 30 cm
    assert st["robots"][victim]["chunks_rejected"] - rejected0 >= 40  # its own key: counted; the owner's: never arrived
    assert st["robots"][victim]["satellite"] == owner and st["robots"][victim]["model_version"] == "scripted"


def test_deploy_hostile_a_robot_cannot_publish_another_robots_observations(fleet):
    liar = session_as(fleet, "robot-rm75-1")
    watcher = session_as(fleet, "host")
    tasks: list[str] = []
    subs = [watcher.declare_subscriber(P.key_obs(rid), lambda s: tasks.append(P.decode(payload_bytes(s.payload)).task))
            for rid in ROBOTS]
    try:
        time.sleep(0.5)
        for k in range(5):
            liar.put(P.key_obs("acone-1"), P.encode(observation("acone-1", 1 + k, task="forged")))
            liar.put(P.key_obs("rm75-1"), P.encode(observation("rm75-1", 1 + k, task="own key")))  # positive control
            time.sleep(0.05)
        time.sleep(0.5)
    finally:
        for s in subs:
            s.undeclare()
        liar.close()
        watcher.close()
    assert "forged" not in tasks and tasks.count("own key") == 5


def test_deploy_status_shows_rates_latency_and_what_went_wrong(fleet):
    """`vista deploy status` (a table) and `--watch` (refreshing until Ctrl-C), after the attacks above."""
    import os
    import signal

    vista = str(Path(sys.executable).parent / "vista")
    p = subprocess.run([vista, "deploy", "status", "--config", fleet.config], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert lines[0].split()[:4] == ["robot", "satellite", "model", "cmd"] and "underrun" in lines[0]
    rows = {line.split()[0]: line for line in lines[1:1 + len(ROBOTS)]}
    assert set(rows) == set(ROBOTS) and all("scripted" in r for r in rows.values())
    assert "obs rejected: state shape" in rows["rm75-1"], rows  # the first attack, counted and shown
    assert any(line.startswith("sat-a ") and "alive" in line for line in lines)
    w = subprocess.Popen([vista, "deploy", "status", "--config", fleet.config, "--watch", "--interval", "0.5"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(4.0)
    w.send_signal(signal.SIGINT)
    out, err = w.communicate(timeout=20)
    assert w.returncode == 0, err
    assert out.count("(Ctrl-C to stop)") >= 2 and "Traceback" not in err
    assert os.path.exists(fleet.config)


# --- deny by default: no identity reaches further than its own keys -------------------------------


class Attack:
    """Run ``fn`` over and over in a thread while the robots' command rates are measured."""

    def __init__(self, fn, period_s: float = 0.05):
        self.fn, self.period_s, self.stop, self.errors = fn, period_s, threading.Event(), []
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while not self.stop.is_set():
            try:
                self.fn()
            except Exception as exc:  # noqa: BLE001 - an attack the router refuses may raise on the attacker's side
                self.errors.append(exc)
            self.stop.wait(self.period_s)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(10)


def held(rates: dict[str, float]) -> None:
    assert all(rate > 0.8 * RATE for rate in rates.values()), rates


def replies(session, key: str, payload: bytes = b"", timeout: float = 0.5) -> list:
    return [r for r in session.get(key, payload=payload, timeout=timeout) if r.ok is not None]


def positions(fleet, rid: str, seconds: float) -> list[np.ndarray]:
    """The robot's reported positions (its observations, read as the host) over ``seconds``."""
    watcher = session_as(fleet, "host")
    seen: list[np.ndarray] = []
    sub = watcher.declare_subscriber(P.key_obs(rid), lambda s: seen.append(P.decode(payload_bytes(s.payload)).state[:3]))
    try:
        time.sleep(seconds)
    finally:
        sub.undeclare()
        watcher.close()
    return seen


def test_deploy_hostile_no_key_commands_another_robot(fleet):
    """A robot's and a satellite's key, on the exact key and on every wildcard that covers it."""
    victim = "acone-1"
    st = positions(fleet, victim, 0.5)
    start = st[-1].copy()
    keys = [P.key_cmd(victim), f"vista/robots/{victim}/*", f"vista/robots/{victim}/**", "vista/robots/a$*/cmd",
            "vista/robots/*/cmd", "vista/robots/**", "vista/**"]
    got: list = []
    sessions = [session_as(fleet, u) for u in ("robot-rm75-1", "satellite-sat-b", "operator")]

    def attack() -> None:
        pose = np.tile(np.concatenate([start + [0.5, 0, 0], [0, 0, 0, 1]]), (2, 1))
        cmd = P.encode(P.Command(victim, 1, time.time_ns() + 50_000_000, pose, np.full(2, 0.04), "evil"))
        for s in sessions:
            for k in keys:
                got.extend(replies(s, k, cmd, timeout=0.2))

    try:
        with Attack(attack, 0.0):
            seen_after = positions(fleet, victim, 3.0)
            rates = commands_keep_coming(fleet, 2.0)
    finally:
        for s in sessions:
            s.close()
    assert got == [], [str(r.ok.key_expr) for r in got]  # not one command reached a robot
    assert max(float(np.linalg.norm(p - start)) for p in seen_after) < 0.06  # its scripted 2 cm circle, not +0.5 m
    held(rates)


def test_deploy_hostile_no_key_takes_over_a_robots_command_stream(fleet):
    """Queryables on other robots' command keys (exact and wildcard) answering "accepted": they
    receive nothing, and every robot keeps executing the host's commands."""
    fake = P.encode(P.CommandReply(accepted=True, queue_len=0))
    taken: list[str] = []
    thieves = [session_as(fleet, u) for u in ("robot-rm75-1", "satellite-sat-a")]
    handles = []

    def steal(q) -> None:
        taken.append(str(q.key_expr))
        q.reply(q.key_expr, fake)

    s0 = fleet.status()
    try:
        for s in thieves:
            for k in ("vista/robots/*/cmd", "vista/robots/acone-1/cmd", "vista/robots/**", "vista/**"):
                handles.append(s.declare_queryable(k, steal))
        time.sleep(3.0)
        s1 = fleet.status()
    finally:
        for h in handles:
            h.undeclare()
        for s in thieves:
            s.close()
    assert taken == []
    dt = s1["uptime_s"] - s0["uptime_s"]
    executed = {rid: (s1["robots"][rid]["robot"]["executed"] - s0["robots"][rid]["robot"]["executed"]) / dt for rid in ROBOTS}
    held(executed)


def test_deploy_hostile_no_robot_reconfigures_a_satellite_or_announces_a_model(fleet):
    robot = session_as(fleet, "robot-rm75-1")
    before = fleet.status()
    empty = json.dumps({"satellite_id": "sat-a", "generation": 999, "robots": [], "model": {"kind": "hold"}}).encode()
    announced = P.encode(P.ModelPublished("evil", 1, "/tmp/evil"))
    acks: list = []

    def attack() -> None:
        for k in ("vista/satellites/sat-a/config", "vista/satellites/sat-a/*", "vista/satellites/**", "vista/**"):
            acks.extend(replies(robot, k, empty, timeout=0.2))
        for k in ("vista/models/published", "vista/models/*", "vista/*/published", "vista/**"):
            robot.put(k, announced)

    try:
        with Attack(attack, 0.05):
            rates = commands_keep_coming(fleet, 3.0)
    finally:
        robot.close()
    after = fleet.status()
    assert acks == []
    for sid in ("sat-a", "sat-b"):
        assert after["satellites"][sid]["announcements"] == before["satellites"][sid]["announcements"]  # none arrived
        assert after["satellites"][sid]["assigned"] and after["satellites"][sid]["model_version"] == "scripted"
    assert {assigned(after, rid) for rid in ROBOTS} <= {"sat-a", "sat-b"}
    held(rates)
    logs = "".join(p.read_text() for p in fleet.logdir.glob("satellite-*.log"))
    assert "Traceback" not in logs


def test_deploy_hostile_no_key_reads_what_is_not_its_own(fleet):
    """A robot sees nothing of another robot (nor the status); a satellite reads observations but
    not the status; the operator reads the status (positive control)."""
    robot, satellite, operator = (session_as(fleet, u) for u in ("robot-rm75-1", "satellite-sat-a", "operator"))
    seen: list[str] = []
    subs = [robot.declare_subscriber(k, lambda s: seen.append(str(s.key_expr)))
            for k in ("vista/robots/acone-1/obs", "vista/robots/*/obs", "vista/health/**", "vista/satellites/**", "vista/**")]
    try:
        time.sleep(1.5)
        assert seen == []
        for who in (robot, satellite):
            assert replies(who, P.KEY_STATUS, timeout=1.0) == []
        assert len(replies(operator, P.KEY_STATUS, timeout=3.0)) == 1
    finally:
        for s in subs:
            s.undeclare()
        for s in (robot, satellite, operator):
            s.close()


# --- a robot's own key cannot starve it ----------------------------------------------------------


def real_epoch(fleet, rid: str) -> tuple[int, int]:
    """(epoch, last seq) of the robot's real stream, read off the wire as the host."""
    watcher = session_as(fleet, "host")
    real: list[P.Observation] = []
    sub = watcher.declare_subscriber(P.key_obs(rid), lambda s: real.append(P.decode(payload_bytes(s.payload))))
    try:
        deadline = time.time() + 5
        while not real and time.time() < deadline:
            time.sleep(0.05)
    finally:
        sub.undeclare()
        watcher.close()
    return real[-1].epoch, real[-1].seq


def test_deploy_hostile_a_seq_jump_costs_only_itself(fleet):
    victim = "r1pro-1"
    epoch, seq = real_epoch(fleet, victim)
    attacker = session_as(fleet, f"robot-{victim}")
    try:
        attacker.put(P.key_obs(victim), P.encode(observation(victim, seq + 9_999, epoch=epoch)))  # within the old window
        time.sleep(0.3)
        rates = commands_keep_coming(fleet, 3.0)
    finally:
        attacker.close()
    held(rates)


def test_deploy_hostile_observations_dated_ahead_never_evict_the_real_ones(fleet):
    victim = "r1pro-1"
    epoch, seq = real_epoch(fleet, victim)
    attacker = session_as(fleet, f"robot-{victim}")
    st0 = fleet.status()
    sent = 48
    try:
        for k in range(sent):
            o = observation(victim, seq + 1 + k, epoch=epoch)
            o.t_ns += 3600 * 10**9  # an hour ahead
            attacker.put(P.key_obs(victim), P.encode(o))
            # 8 Hz: with the robot's own 10 Hz, under the key's budget of 2 x 10 Hz, so most reach
            # the timestamp check (a loaded machine delivers some in bursts: the rate limit takes those)
            time.sleep(1 / 8)
        rates = commands_keep_coming(fleet, 3.0)
    finally:
        attacker.close()
    st = fleet.status()
    sat = assigned(st, victim)
    before = st0["satellites"][sat]["rejected_by_robot"].get(victim, {})
    after = st["satellites"][sat]["rejected_by_robot"][victim]
    delta = {why: n - before.get(why, 0) for why, n in after.items()}
    assert delta.get("future timestamp", 0) >= sent // 2, delta  # the timestamp rule refused them, not only the rate
    assert sum(delta.values()) >= sent, delta  # and none was taken
    held(rates)


def test_deploy_hostile_an_observation_flood_stalls_no_other_robot(fleet):
    victim = "r1pro-1"
    attacker = session_as(fleet, f"robot-{victim}")
    payload = P.encode(observation(victim, 1))

    def flood() -> None:
        for _ in range(200):  # ~4,000 observations a second
            attacker.put(P.key_obs(victim), payload)

    try:
        with Attack(flood, 0.05):
            during = commands_keep_coming(fleet, 3.0)
        time.sleep(0.5)
        after = commands_keep_coming(fleet, 2.0)
    finally:
        attacker.close()
    held({rid: r for rid, r in during.items() if rid != victim})  # the others, throughout
    held(after)  # and the victim, once its own key stops flooding
    st = fleet.status()
    assert st["satellites"][assigned(st, victim)]["rejected_by_robot"][victim].get("rate limit", 0) > 1000


# --- no one stops everyone --------------------------------------------------------------------


def test_deploy_hostile_status_query_floods_do_not_stall_control(fleet):
    robot, operator = session_as(fleet, "robot-rm75-1"), session_as(fleet, "operator")
    answered: list = []

    def flood() -> None:
        for s in (robot, operator):
            for _ in range(150):  # 3,000 a second from each
                answered.append(s.get(P.KEY_STATUS, timeout=0.5))

    try:
        with Attack(flood, 0.05):
            rates = executed_rates(fleet, 3.0)  # from the robots' own health: the status is what is flooded
        time.sleep(1.0)
        st = fleet.status()
    finally:
        robot.close()
        operator.close()
    held(rates)
    assert st["refused"]["status: rate limit"] > 100  # the operator's flood: answered with an error at once


def executed_rates(fleet, seconds: float) -> dict[str, float]:
    """Commands each robot executed per second over ``seconds``, from its health messages (read as the host)."""
    watcher = session_as(fleet, "host")
    first: dict[str, tuple[int, int]] = {}
    last: dict[str, tuple[int, int]] = {}

    def on(sample) -> None:
        h = P.decode(payload_bytes(sample.payload), P.Health)
        first.setdefault(h.node_id, (h.t_ns, h.status["executed"]))
        last[h.node_id] = (h.t_ns, h.status["executed"])

    subs = [watcher.declare_subscriber(P.key_health("robots", rid), on) for rid in ROBOTS]
    try:
        time.sleep(seconds)
    finally:
        for sub in subs:
            sub.undeclare()
        watcher.close()
    return {rid: (last[rid][1] - first[rid][1]) / max(1e-9, (last[rid][0] - first[rid][0]) / 1e9) if rid in last else 0.0
            for rid in ROBOTS}


def test_deploy_hostile_idle_connections_do_not_lock_out_a_restarting_node(fleet):
    import socket

    host, port = fleet.cfg.connect[0].removeprefix("tcp/").rsplit(":", 1)
    idle = []
    try:
        for _ in range(101):
            idle.append(socket.create_connection((host, int(port)), timeout=2))
        t0 = time.monotonic()
        s = session_as(fleet, "operator")  # a node that restarts now
        try:
            assert len(replies(s, P.KEY_STATUS, timeout=3.0)) == 1
        finally:
            s.close()
        assert time.monotonic() - t0 < 2.0
        held(commands_keep_coming(fleet, 1.0))
    finally:
        for sock in idle:
            sock.close()


# --- malformed and spoofed --------------------------------------------------------------------


def test_deploy_hostile_malformed_messages_are_counted_never_a_traceback(fleet):
    import msgpack

    robot, satellite = session_as(fleet, "robot-rm75-1"), session_as(fleet, "satellite-sat-a")
    body = msgpack.unpackb(P.encode(observation("rm75-1", 1)), raw=False)
    body["state"] = {"nd": "float64", "shape": [1 << 23, 1 << 23, 1 << 23, 1 << 23], "data": b"\x00" * 8}  # overflows int64
    overflow = msgpack.packb(body, use_bin_type=True)
    bad_health = msgpack.unpackb(P.encode(P.Health("sat-a", "satellite", time.time_ns(), {})), raw=False)
    bad_health["status"] = {"rejected_by_robot": {"rm75-1": "many"}, "robots": [["nested"]]}
    try:
        for _ in range(5):
            robot.put(P.key_obs("rm75-1"), overflow)
            satellite.put(P.key_health("satellites", "sat-a"), msgpack.packb(bad_health, use_bin_type=True))
            time.sleep(0.1)
        rates = commands_keep_coming(fleet, 2.0)
    finally:
        robot.close()
        satellite.close()
    st = fleet.status()
    held(rates)
    assert st["satellites"][assigned(st, "rm75-1")]["rejected_by_robot"]["rm75-1"].get("malformed", 0) >= 1
    assert st["refused"].get("health: health of a satellite", 0) >= 1, st["refused"]
    status = subprocess.run([str(Path(sys.executable).parent / "vista"), "deploy", "status", "--config", fleet.config],
                            capture_output=True, text=True, timeout=60)
    assert status.returncode == 0 and "Traceback" not in status.stderr, status.stderr
    for log in fleet.logdir.glob("*.log"):
        text = log.read_text()
        assert "Traceback" not in text and "callback error" not in text, (log.name, text[-2000:])
