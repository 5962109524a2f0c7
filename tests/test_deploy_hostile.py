"""Attacks on the deployment service, each from a real identity of the fleet, against separate
processes on loopback (host + router, two satellites, two robots): one identity per node, made by
``vista deploy keys``; chunks bound to the satellite the host assigned; observations validated
before any policy sees them. ``pytest -k 'deploy and hostile'`` selects them."""

from __future__ import annotations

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
ROBOTS = ("rm75-1", "acone-1")
pytestmark = pytest.mark.slow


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
    assert served_by["rejected_by_robot"]["rm75-1"]["state shape"] >= 10, served_by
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
    rows = {line.split()[0]: line for line in lines[1:3]}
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
