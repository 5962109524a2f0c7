"""The deployment service as separate processes on loopback: 3 simulated robots (one per
embodiment), 2 satellites serving tiny VISTA checkpoints, the host. Rates, bounded queues, no stale
commands; authentication and access control; malformed commands; a published checkpoint switching
every robot; a killed satellite's robots reassigned (timed)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from vista_cli.deploy import Service
from vista_core.deploy import protocol as P
from vista_core.deploy.session import Credentials, open_client, payload_bytes

REPO = Path(__file__).resolve().parents[1]
RATE = 20.0
USERS = {"host": "h-secret", "robot": "r-secret", "satellite": "s-secret"}

pytestmark = [pytest.mark.slow, pytest.mark.serial]  # rate floors and stop times: run alone


@pytest.fixture(scope="module")
def service(tmp_path_factory, free_port):
    from vista_core.learn.checkpoint import Registry
    from vista_core.learn.config import load_config
    from vista_core.learn.example_data import make_example_data
    from vista_core.learn.trainer import train

    root = tmp_path_factory.mktemp("deploy")
    data = make_example_data(root / "data")
    reg = root / "registry"
    for seed in (0, 1):  # two versions of the same model
        train(load_config(REPO / "examples" / "train" / "tiny.yaml", "stage2",
                          [f"data.lerobot={data['lerobot']}", f"registry={reg}", "steps=3", "init_from=null", f"seed={seed}"]))
    Registry(reg).publish("tiny", 1)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = {"listen": [endpoint], "connect": [endpoint],
           "security": {"host_user": "host", "users": {u: {"password": p} for u, p in USERS.items()}},
           # shared users (one for the robots, one for the satellites) still work; one per node is the
           # default (tests/test_deploy_hostile.py)
           "robots": [{"id": f"{e}-1", "embodiment": e, "control_hz": RATE, "obs_hz": 10, "user": "robot"}
                      for e in ("rm75", "acone", "r1pro")],
           "satellites": [{"id": "sat-a", "user": "satellite"}, {"id": "sat-b", "user": "satellite"}],
           "model": {"kind": "vista", "registry": str(reg), "name": "tiny", "version": "published", "device": "cpu"},
           "timing": {"health_timeout_s": 1.0}, "workdir": str(root / "work")}
    path = root / "deploy.yaml"
    path.write_text(yaml.safe_dump(cfg))
    svc = Service(path, root / "logs")
    svc.start()
    try:
        svc.wait_until_serving(120)
        svc.endpoint, svc.registry = endpoint, reg
        yield svc
    finally:
        codes = svc.stop()
        print("exit codes", codes)


def _rates(s0: dict, s1: dict) -> dict[str, tuple[float, float, float]]:
    """(sent Hz, executed Hz, the robot's own loop Hz) per robot between two status snapshots."""
    dt = s1["uptime_s"] - s0["uptime_s"]
    return {rid: ((r1["commands_sent"] - s0["robots"][rid]["commands_sent"]) / dt,
                  (r1["robot"]["executed"] - s0["robots"][rid]["robot"]["executed"]) / dt,
                  # "its rate": the robot's own control loop (20 Hz, less when other tenants load the
                  # shared machine -- then no service could command it faster); over its last 200 ticks
                  min(RATE, r1["robot"]["control_hz"]))
            for rid, r1 in s1["robots"].items()}


def test_every_robot_is_commanded_at_its_rate_with_bounded_queues(service):
    # the rate is judged over 4 s windows; on a shared 2-core machine another tenant can starve the
    # satellites' inference for a few seconds, so up to three windows are tried and one must meet
    # every bound for every robot (the queue and staleness bounds hold over the whole run)
    for _ in range(3):
        s0 = service.status()
        time.sleep(4.0)
        s1 = service.status()
        rates = _rates(s0, s1)
        if all(sent > 0.9 * loop and done > 0.85 * loop and loop > 0.75 * RATE for sent, done, loop in rates.values()):
            break
    assert set(s1["robots"]) == {"rm75-1", "acone-1", "r1pro-1"}
    for rid, r1 in s1["robots"].items():
        sent_hz, executed_hz, loop_hz = rates[rid]
        assert loop_hz > 0.75 * RATE, (rid, loop_hz)
        assert sent_hz > 0.9 * loop_hz, (rid, sent_hz, loop_hz)
        assert executed_hz > 0.85 * loop_hz, (rid, executed_hz, loop_hz)
        assert r1["robot"]["queue_max"] <= 3 and r1["queue_len_max"] <= 3  # bounded: target 2, + the one in flight
        # no stale command executed: every executed one was at most stale_s past its time; drops are rare
        assert r1["robot"]["max_executed_lateness_ms"] <= 250.0 and r1["commands_rejected"] == 0
        assert r1["robot"]["stale_dropped"] <= 0.01 * r1["robot"]["executed"]
        assert r1["model_version"] == "tiny@v0001" and r1["robot"]["model_version"] == "tiny@v0001"
    assert sorted(len(s["assigned"]) for s in s1["satellites"].values()) == [1, 2]


def test_only_the_host_can_command_a_robot_and_malformed_commands_are_rejected(service):
    import zenoh

    with pytest.raises(zenoh.ZError):  # no credentials: the router refuses the link
        open_client([service.endpoint], None)
    with pytest.raises(zenoh.ZError):  # wrong password
        open_client([service.endpoint], Credentials("host", "guess"))
    robot = open_client([service.endpoint], Credentials("robot", USERS["robot"]))
    intruder = open_client([service.endpoint], Credentials("satellite", USERS["satellite"]))
    host = open_client([service.endpoint], Credentials("host", USERS["host"]))
    victim = "rm75-1"  # a real robot process: it answers every command that reaches it
    try:
        time.sleep(0.5)
        pose = np.tile([0.4, 0.0, 0.4, 0, 0, 0, 1.0], (2, 1))
        cmd = P.Command(victim, 1, time.time_ns() + 10**8, pose, np.full(2, 0.03))
        for who in (intruder, robot):  # a satellite's and a robot's identity: the query never reaches it
            assert [r for r in who.get(P.key_cmd(victim), payload=P.encode(cmd), timeout=1.0) if r.ok is not None] == []
        # nor can they reconfigure a satellite
        for who in (intruder, robot):
            assert [r for r in who.get(P.key_config("sat-a"), payload=b"{}", timeout=1.0) if r.ok is not None] == []
        # a robot user cannot pose as a satellite: its action chunks never reach a subscriber
        seen: list[str] = []
        sub = host.declare_subscriber(P.key_chunk("sat-a", victim), lambda smp: seen.append(P.decode(payload_bytes(smp.payload)).satellite_id))
        chunk = P.ActionChunk(victim, 1, time.time_ns(), 0.05, np.tile(pose, (4, 1, 1)), np.full((4, 2), 0.03), "x")
        time.sleep(0.3)
        chunk.satellite_id = "fake"
        robot.put(P.key_chunk("sat-a", victim), P.encode(chunk))
        chunk.satellite_id = "probe"
        intruder.put(P.key_chunk("sat-a", victim), P.encode(chunk))  # the satellite user may (positive control)
        time.sleep(0.5)
        sub.undeclare()
        assert "fake" not in seen and "probe" in seen
        # the host user can command (positive control): the robot answers
        ok = [P.decode(payload_bytes(r.ok.payload)) for r in host.get(P.key_cmd(victim), payload=P.encode(cmd), timeout=2.0) if r.ok]
        assert len(ok) == 1 and isinstance(ok[0], P.CommandReply)
        # malformed: rejected with its reason, logged, counted
        bad = [P.decode(payload_bytes(r.ok.payload)) for r in host.get(P.key_cmd(victim), payload=b"\x93garbage", timeout=2.0) if r.ok]
        assert len(bad) == 1 and not bad[0].accepted and bad[0].reason.startswith("malformed:")
        deadline = time.time() + 10
        while time.time() < deadline and not service.status()["robots"][victim]["robot"].get("malformed"):
            time.sleep(0.25)
        assert service.status()["robots"][victim]["robot"]["malformed"] >= 1
        assert "rejected a command: malformed" in (service.logdir / f"robot-{victim}.log").read_text()
    finally:
        for s in (robot, intruder, host):
            s.close()


def test_publishing_a_checkpoint_switches_every_robot_without_stopping(service):
    from prefect import flow

    from flows.publish import publish_checkpoint

    @flow
    def warm_up() -> None:
        return None

    # this test process's Prefect API server starts now, before the measured window: its start takes
    # both cores of a 2-core machine for ~20 s, which is the harness's cost, not the switch's
    warm_up()
    # the loops' rate on this machine now, before the switch: a shared 2-core machine under other
    # tenants' load runs them below 20 Hz without any switch (the switch is judged against this)
    b0 = service.status()
    time.sleep(3.0)
    s0 = service.status()
    base = {rid: (r["commands_sent"] - b0["robots"][rid]["commands_sent"]) / (s0["uptime_s"] - b0["uptime_s"])
            for rid, r in s0["robots"].items()}
    t0 = time.time()

    def watch() -> dict:
        st, now = service.status(), time.time()
        for rid, r in st["robots"].items():
            if r["commands_sent"] > seen[rid][1]:
                longest[rid] = max(longest[rid], now - seen[rid][0])
                seen[rid] = (now, r["commands_sent"])
        return st

    out = publish_checkpoint(registry=str(service.registry), name="tiny", version=2, connect=[service.endpoint],
                             user="host", password=USERS["host"])
    assert out["announced"] and out["version"] == 2
    # from the announcement on (the satellites reload after it): the last time each robot's count grew
    seen = {rid: (time.time(), r["commands_sent"]) for rid, r in service.status()["robots"].items()}
    longest = dict.fromkeys(seen, 0.0)
    deadline = time.time() + 30
    while time.time() < deadline:
        st = watch()
        if all(r["robot"].get("model_version") == "tiny@v0002" for r in st["robots"].values()):
            break
        time.sleep(0.25)
    switched_after = time.time() - t0
    for _ in range(8):  # and on past the switch
        time.sleep(0.25)
        st = watch()
    assert all(r["robot"]["model_version"] == "tiny@v0002" for r in st["robots"].values()), st["robots"]
    dt = st["uptime_s"] - s0["uptime_s"]
    for rid, r in st["robots"].items():
        # the loop never stopped: commands kept coming between any two looks (every ~0.25 s, the
        # look's own time included); the rate through the switch dips on 2 loaded cores (reload)
        assert longest[rid] < 1.5, (rid, longest[rid])
        rate = (r["commands_sent"] - s0["robots"][rid]["commands_sent"]) / dt
        assert rate > 0.6 * min(RATE, base[rid]), (rid, rate, base[rid])
        assert r["robot"]["max_executed_lateness_ms"] <= 250.0  # anything older was dropped, never executed
        print(f"{rid}: {r['robot']['stale_dropped']} stale commands dropped during the switch; longest gap "
              f"{longest[rid]:.2f} s; {rate:.1f} Hz through it ({base[rid]:.1f} Hz just before)")
    assert all(s.get("reloads", 0) >= 1 for s in st["satellites"].values() if s["assigned"])
    print(f"switched to v2 {switched_after:.2f} s after publish_checkpoint was called")


def test_a_hung_satellite_is_caught_by_its_health_timeout(service):
    import os
    import signal

    st = service.status()
    victim = min(st["satellites"], key=lambda s: (len(st["satellites"][s]["assigned"]), s))
    orphans = st["satellites"][victim]["assigned"]
    assert orphans
    pid = service.procs[f"satellite-{victim}"].pid
    os.kill(pid, signal.SIGSTOP)  # alive to the router (its link stays open), silent to the host
    t_stop = time.time()
    try:
        deadline = t_stop + 15
        event = None
        while time.time() < deadline and event is None:
            st = service.status()
            hits = [e for e in st["reassignments"] if e["satellite"] == victim and e["reason"].startswith("no health")
                    and set(e["recovery_s"]) >= set(orphans) and e["detected_unix"] >= t_stop]  # this stop's event
            event = hits[-1] if hits else None
            time.sleep(0.1)
        assert event is not None, st["reassignments"]
        detect_s = event["detected_unix"] - t_stop
        print(f"hung satellite detected after {detect_s:.2f} s; its robots served again {max(event['recovery_s'].values()):.3f} s later")
        # health_timeout_s = 1.0 after the last health (sent every 0.25 s): the host's own measure of the
        # silence is at least that (a satellite already starved by another tenant before the stop can go
        # silent earlier than the stop), and the stop is caught promptly
        silence_s = float(event["reason"].split("no health for ", 1)[1].split(" s", 1)[0])
        assert 1.0 <= silence_s < 2.5 and detect_s < 2.5, (silence_s, detect_s)
    finally:
        os.kill(pid, signal.SIGCONT)
    deadline = time.time() + 15  # back again: it takes robots over once more (balanced 2 + 1)
    while time.time() < deadline:
        st = service.status()
        if st["satellites"][victim]["alive"] and sorted(len(s["assigned"]) for s in st["satellites"].values()) == [1, 2]:
            break
        time.sleep(0.2)
    assert st["satellites"][victim]["alive"] and sorted(len(s["assigned"]) for s in st["satellites"].values()) == [1, 2]
    time.sleep(1.0)
    assert all(r["satellite"] is not None for r in service.status()["robots"].values())


def test_a_killed_satellites_robots_are_reassigned(service):
    st = service.status()
    victim = max(st["satellites"], key=lambda s: len(st["satellites"][s]["assigned"]))
    orphans = st["satellites"][victim]["assigned"]
    survivor = next(s for s in st["satellites"] if s != victim)
    before = {rid: st["robots"][rid]["commands_sent"] for rid in orphans}
    service.kill(f"satellite-{victim}")
    t_kill = time.time()
    deadline = t_kill + 20
    event = None
    while time.time() < deadline:
        st = service.status()
        ev = [e for e in st["reassignments"] if e["satellite"] == victim]
        if ev and set(ev[-1]["recovery_s"]) >= set(orphans):
            event = ev[-1]
            break
        time.sleep(0.1)
    assert event is not None, st
    assert set(st["satellites"][survivor]["assigned"]) == set(st["robots"])
    detect_s = event["detected_unix"] - t_kill
    recovery = max(event["recovery_s"].values())
    print(f"satellite death detected after {detect_s:.3f} s ({event['reason']}); first chunk from the survivor "
          f"{recovery:.3f} s later")
    assert detect_s < 1.5 and recovery < 2.0
    time.sleep(2.0)
    st = service.status()
    for rid in orphans:
        assert st["robots"][rid]["commands_sent"] - before[rid] > 0.5 * 2.0 * RATE
        assert st["robots"][rid]["satellite"] == survivor

