"""Deployment latency and control rate versus the number of robots (dummy policy, loopback).

For each robot count N it starts, as separate processes, the host, one satellite running the
``hold`` (dummy) policy and N echo robots (no physics, 16 px images), all authenticated, and
measures over a window:

* observation-to-queued-command latency: robot side, from an observation's timestamp to the
  moment the first command computed from the chunk answering it is in the robot's queue
  (p50 / p99 over every robot);
* achievable control rate: each robot asks for ``--hz`` commands per second; the rate the host
  actually delivers (commands accepted per second per robot, mean and minimum), and the late ones;
* the breakdown of that latency, from the host's ``latency_breakdown_ms`` (one clock: every
  process runs on this machine): observation publish -> satellite receipt, the satellite's wait
  for its batch, inference (model time), chunk publish -> host receipt, the host's wait for the
  robot's next control tick (up to one period: commands go out at the robot's rate), and the
  command query -> queued reply.

Baseline in the same run: a bare Zenoh query/reply round trip on the same router with a payload
of one command, in a tight loop from one client — the transport's own ceiling for one robot.

Usage: python benchmarks/deploy_latency.py [--robots 1,3,8] [--hz 30] [--seconds 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from local_services import free_port


USERS = {"host": "bench-h", "robot": "bench-r", "satellite": "bench-s"}


def config(n: int, hz: float, port: int, root: Path) -> Path:
    ep = f"tcp/127.0.0.1:{port}"
    cfg = {"listen": [ep], "connect": [ep], "security": {"users": {u: {"password": p} for u, p in USERS.items()}},
           "robots": [{"id": f"r{i}", "embodiment": "echo", "sim": "echo", "control_hz": hz, "obs_hz": 20, "image_size": 16,
                       "user": "robot"} for i in range(n)],
           "satellites": [{"id": "sat", "user": "satellite"}], "model": {"kind": "hold", "chunk_size": 50, "version": "dummy"},
           "timing": {"startup_wait_s": 1.0}, "workdir": str(root / "work"), "max_batch": 16,
           "safety": {"workspace_min": [-2, -2, -2], "workspace_max": [2, 2, 2]}}
    path = root / f"bench-{n}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def baseline_rtt(seconds: float) -> float:
    from vista_core.deploy import protocol as P
    from vista_core.deploy.session import Credentials, Security, open_client, open_router

    port = free_port()
    ep = [f"tcp/127.0.0.1:{port}"]
    root = Path(tempfile.mkdtemp())
    router = open_router(ep, Security(users=dict(USERS), robots={"b": "robot"}), root)  # the same rules as a fleet
    server = open_client(ep, Credentials("robot", USERS["robot"]))
    reply = P.encode(P.CommandReply(accepted=True, queue_len=1))
    q = server.declare_queryable("vista/robots/b/cmd", lambda query: query.reply(query.key_expr, reply))
    client = open_client(ep, Credentials("host", USERS["host"]))
    cmd = P.encode(P.Command("b", 1, 0, np.tile([0.4, 0, 0.4, 0, 0, 0, 1.0], (2, 1)), np.zeros(2)))
    time.sleep(0.3)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        list(client.get("vista/robots/b/cmd", payload=cmd, timeout=1.0))
        n += 1
    rate = n / (time.perf_counter() - t0)
    q.undeclare()
    for s in (client, server, router):
        s.close()
    return rate


def main() -> None:
    from vista_cli.deploy import Service

    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", default="1,3,8")
    ap.add_argument("--hz", type=float, default=30.0)
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="vista-deploy-bench-"))
    print(f"baseline: bare Zenoh query/reply with one command payload: {baseline_rtt(3.0):.0f} round trips/s (one client)")
    print(f"requested rate {args.hz:g} Hz per robot; dummy policy, H = 50; window {args.seconds:g} s")
    print(f"{'robots':>6} {'mean Hz':>8} {'min Hz':>7} {'late':>6} {'obs->queued p50':>16} {'p99':>8} {'mean batch':>10}")
    for n in [int(x) for x in args.robots.split(",")]:
        svc = Service(config(n, args.hz, free_port(), root), root / f"logs-{n}")
        svc.start()
        try:
            s0 = svc.wait_until_serving(120)
            time.sleep(1.0)
            s0 = svc.status()
            time.sleep(args.seconds)
            s1 = svc.status()
        finally:
            svc.stop()
        dt = s1["uptime_s"] - s0["uptime_s"]
        rates = [(s1["robots"][r]["commands_accepted"] - s0["robots"][r]["commands_accepted"]) / dt for r in s1["robots"]]
        late = sum(s1["robots"][r]["commands_late"] - s0["robots"][r]["commands_late"] for r in s1["robots"])
        p50 = np.median([s1["robots"][r]["robot"]["latency_ms_p50"] for r in s1["robots"]])
        p99 = max(s1["robots"][r]["robot"]["latency_ms_p99"] for r in s1["robots"])
        batch = s1["satellites"]["sat"].get("mean_batch", 0.0)
        print(f"{n:>6} {np.mean(rates):>8.1f} {min(rates):>7.1f} {late:>6} {p50:>13.1f} ms {p99:>5.1f} ms {batch:>10.2f}")
        b = s1.get("latency_breakdown_ms")
        if b:
            print("       breakdown p50/p99 ms: " + ", ".join(f"{k} {v['p50']:.1f}/{v['p99']:.1f}" for k, v in b.items()))
            beyond = {k: v for k, v in b.items() if k not in ("inference", "host_wait_for_tick", "total")}
            print(f"       pipeline beyond model time and the tick wait: p50 {sum(v['p50'] for v in beyond.values()):.1f} ms, "
                  f"sum of p99s {sum(v['p99'] for v in beyond.values()):.1f} ms")


if __name__ == "__main__":
    main()
