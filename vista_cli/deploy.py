"""``vista deploy``: the processes of the deployment service and the loopback demo.

``up`` runs the host (router + orchestration + ensembling/routing), ``satellite`` a compute node,
``robot-sim`` a MuJoCo simulated robot, ``status`` asks the host for its snapshot, and ``demo``
starts three simulated robots (one per embodiment), two satellites and the host as separate
processes with ``examples/deploy/demo.yaml``, runs for N seconds, prints per-robot statistics
and stops every process.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, NoReturn

REPO = Path(__file__).resolve().parents[1]
DEMO_CONFIG = REPO / "examples" / "deploy" / "demo.yaml"


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def exit_service(code: int) -> NoReturn:
    """End a service process (host, satellite, robot) once it has closed its Zenoh session: flush
    the log and the output, then exit without the interpreter's finalization. Zenoh's own threads
    may still enter Python for a moment after the session closes; one that does while Python
    finalizes is ended with a forced unwind that the Rust side catches, and glibc aborts the
    process ("FATAL: exception not rethrown", exit -6: a satellite, twice, both on a loaded machine:
    once in a CI run, once in five demo runs under load)."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed, or a broken pipe: nothing more to say
            pass
    os._exit(code)


def _logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")


def run_host(config: str, verbose: bool = True) -> int:
    from vista_core.deploy.config import load_deploy_config
    from vista_core.deploy.host import Host

    _logging(verbose)
    cfg = load_deploy_config(config)
    stop = _stop_on_signals()
    try:
        host = Host(cfg, arms={r.id: _n_arms(r.embodiment) for r in cfg.robots})
    except Exception as exc:  # zenoh.ZError: the router cannot listen there (in use, no such address)
        raise Unreachable(f"the host cannot listen on {', '.join(cfg.listen)}: "
                          f"{str(exc).splitlines()[0].split(' at /')[0] if str(exc) else type(exc).__name__}") from None
    host.start()
    print(f"vista deploy: host up on {', '.join(cfg.listen)}: {len(cfg.robots)} robots, {len(cfg.satellites)} satellites", flush=True)
    stop.wait()
    host.stop()
    return 0


def _n_arms(embodiment: str) -> int:
    """Arms of a shipped or user robot (2 when it is not one we can load: its policy will say)."""
    try:
        import robots

        return len(robots.load(embodiment).arms)
    except Exception:  # noqa: BLE001
        return 2


def _cpu_threads(n: int) -> None:
    """Inference on ``n`` CPU threads: torch's default (every core, spinning OpenMP workers) in each of
    several satellites on one machine starves the host's and the robots' control loops."""
    try:
        import torch
    except ImportError:  # a policy without torch
        return
    torch.set_num_threads(n)


class Unreachable(ConnectionError):
    """A node could not open its session to the router (the text says which step failed)."""


def connect_as(cfg, user: str, timeout_s: float | None = None):
    """A client session as ``user``, or :class:`Unreachable` saying why not (nothing listens, the
    TLS handshake failed, or the router refused the identity)."""
    from vista_core.deploy.session import open_client, why_unreachable

    try:
        return open_client(cfg.connect, cfg.credentials(user), cfg.client_extra(), timeout_s=timeout_s)
    except Exception:  # zenoh.ZError says only "Unable to connect"
        raise Unreachable(why_unreachable(cfg.connect, cfg.tls.ca if cfg.tls else None, user)) from None


def run_satellite(config: str, sid: str, verbose: bool = True) -> int:
    from vista_core.deploy.config import load_deploy_config
    from vista_core.deploy.satellite import Satellite

    _logging(verbose)
    cfg = load_deploy_config(config)
    entry = cfg.satellite(sid)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)  # a container's share
    _cpu_threads(entry.threads or max(1, cores // max(1, len(cfg.satellites))))
    stop = _stop_on_signals()
    session = connect_as(cfg, cfg.satellite_user(entry))
    sat = Satellite(session, sid, cfg.timing.health_period_s)
    print(f"vista deploy: satellite {sid} idle, waiting for its configuration", flush=True)
    sat.run(stop)
    sat.close()
    session.close()
    return 0


def run_robot_sim(config: str, rid: str, verbose: bool = True) -> int:
    from vista_core.deploy.config import load_deploy_config
    from vista_core.deploy.robot_node import EchoRobot, RobotNode

    _logging(verbose)
    cfg = load_deploy_config(config)
    r = cfg.robot(rid)
    stop = _stop_on_signals()
    if r.sim == "echo":
        robot = EchoRobot(["left", "right"], image_size=r.image_size)
    else:
        from robots.sim_robot import MujocoSimRobot

        robot = MujocoSimRobot(r.embodiment, r.control_hz, r.image_size)
    session = connect_as(cfg, cfg.robot_user(r))
    node = RobotNode(session, robot, rid, control_hz=r.control_hz, obs_hz=r.obs_hz, safety=r.safety or cfg.safety,
                     stale_s=cfg.timing.stale_s, queue_max=r.queue_max, task=r.task, embodiment=r.embodiment,
                     health_period_s=cfg.timing.health_period_s)
    print(f"vista deploy: robot {rid} ({r.embodiment}) at {r.control_hz:g} Hz", flush=True)
    node.run(stop)
    node.close()
    session.close()
    return 0


def fetch_status(config: str, timeout: float = 3.0, user: str | None = None) -> dict[str, Any]:
    """The host's status as ``user`` (default :meth:`DeployConfig.status_user`), within about
    ``timeout`` seconds in all (the connection's handshake included); TimeoutError says why not."""
    from vista_core.deploy.config import load_deploy_config
    from vista_core.deploy.host import query_status
    cfg = load_deploy_config(config)
    deadline = time.monotonic() + timeout
    try:
        session = connect_as(cfg, user or cfg.status_user(), timeout_s=timeout)
    except Unreachable as exc:
        raise TimeoutError(str(exc)) from None
    try:
        return query_status(session, max(0.1, deadline - time.monotonic()))
    finally:
        session.close()


def _ms(v: Any) -> str:
    return "-" if v is None else f"{v:.0f}"


def status_table(st: dict[str, Any]) -> str:
    """The host's snapshot as a table: per robot its satellite, model, commanded and executed Hz,
    latency, clamped, underruns, stale drops and the last problem; per satellite its robots, batch
    and inference time."""
    lines = [f"{'robot':<12} {'satellite':<10} {'model':<14} {'cmd Hz':>7} {'exec Hz':>7} {'lat p50':>7} {'p99 ms':>6} "
             f"{'clamped':>7} {'underrun':>8} {'stale':>5}  problem"]
    sat_rejects: dict[str, dict[str, int]] = {}
    for s in st["satellites"].values():
        for rid, reasons in (s.get("rejected_by_robot") or {}).items():
            for k, n in reasons.items():
                sat_rejects.setdefault(rid, {})[k] = sat_rejects.setdefault(rid, {}).get(k, 0) + n
    for rid, r in st["robots"].items():
        rb = r.get("robot") or {}
        problems = {**{f"host: {k}": n for k, n in r.get("reject_reasons", {}).items()},
                    **{f"robot: {k}": n for k, n in (rb.get("reject_reasons") or {}).items()},
                    **{f"obs rejected: {k}": n for k, n in sat_rejects.get(rid, {}).items()}}
        if r.get("chunks_rejected"):
            problems["chunks rejected"] = r["chunks_rejected"]
        if r.get("command_timeouts"):
            problems["timeouts"] = r["command_timeouts"]
        problem = ", ".join(f"{k} ×{n}" for k, n in sorted(problems.items(), key=lambda kv: -kv[1])[:2]) or "-"
        lines.append(f"{rid:<12} {r['satellite'] or '-':<10} {(r['model_version'] or '-')[:14]:<14} {r['control_hz']:>7.1f} "
                     f"{rb.get('control_hz', 0.0):>7.1f} {_ms(rb.get('latency_ms_p50')):>7} {_ms(rb.get('latency_ms_p99')):>6} "
                     f"{rb.get('clamped', 0):>7} {rb.get('underruns', 0):>8} {rb.get('stale_dropped', 0):>5}  {problem}")
    lines.append(f"{'satellite':<12} {'state':<6} {'robots':<24} {'batch':>5} {'infer p50':>9} {'p99 ms':>6}")
    for sid, s in st["satellites"].items():
        lines.append(f"{sid:<12} {'alive' if s['alive'] else 'dead':<6} {','.join(s['assigned']) or '-':<24} "
                     f"{s.get('mean_batch') or 0:>5.2f} {_ms(s.get('inference_ms_p50')):>9} {_ms(s.get('inference_ms_p99')):>6}")
    for e in st.get("config_errors", [])[-2:]:
        lines.append(f"config error: {e}")
    return "\n".join(lines)


def watch_status(config: str, interval: float = 1.0, timeout: float = 3.0, out=sys.stdout, user: str | None = None) -> int:
    """Refresh :func:`status_table` every ``interval`` seconds until Ctrl-C (a terminal is
    redrawn in place; a pipe gets one table per refresh)."""
    stop = _stop_on_signals()
    while not stop.is_set():
        text = status_table(fetch_status(config, timeout, user))
        if out.isatty():
            out.write("\x1b[H\x1b[2J")
        out.write(f"{time.strftime('%H:%M:%S')}  (Ctrl-C to stop)\n{text}\n")
        out.flush()
        stop.wait(interval)
    return 0


def robot_summary(status: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {rid: {"embodiment": r["embodiment"], "satellite": r["satellite"], "commands_sent": r["commands_sent"],
                  "commands_rejected": r["commands_rejected"], "commands_late": r["commands_late"], "control_hz": r["control_hz"],
                  "model_version": r["model_version"], "queue_len_max": r["queue_len_max"],
                  "executed": r["robot"].get("executed"), "stale_dropped": r["robot"].get("stale_dropped"),
                  "max_executed_lateness_ms": r["robot"].get("max_executed_lateness_ms")}
            for rid, r in status["robots"].items()}


class Service:
    """The processes of a deployment on this machine (host, satellites, simulated robots)."""

    def __init__(self, config: str | Path, logdir: str | Path):
        from vista_core.deploy.config import load_deploy_config

        self.config = str(Path(config).resolve())  # the processes run in the repository's folder
        self.cfg = load_deploy_config(self.config)
        self.logdir = Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}
        self.stop_s: dict[str, float] = {}

    def spawn(self, name: str, *args: str) -> subprocess.Popen:
        log = open(self.logdir / f"{name}.log", "w")
        p = subprocess.Popen([sys.executable, "-m", "vista_cli.main", "deploy", *args], stdout=log, stderr=subprocess.STDOUT,
                             cwd=str(REPO), start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.procs[name] = p
        return p

    def start(self) -> None:
        self.spawn("host", "up", self.config)
        time.sleep(1.0)  # the router must listen before clients connect
        for r in self.cfg.robots:
            self.spawn(f"robot-{r.id}", "robot-sim", "--config", self.config, "--id", r.id)
        for s in self.cfg.satellites:
            self.spawn(f"satellite-{s.id}", "satellite", "--config", self.config, "--id", s.id)

    def status(self) -> dict[str, Any]:
        return fetch_status(self.config)

    def wait_until_serving(self, timeout: float = 90.0) -> dict[str, Any]:
        deadline = time.time() + timeout
        last: Exception | None = None
        while time.time() < deadline:
            for name, p in self.procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{name} exited with {p.returncode}; see {self.logdir / (name + '.log')}")
            try:
                st = self.status()
                sats = st["satellites"]
                # every robot commanded and, with robots enough, every configured satellite serving some
                busy = all(sats.get(s.id, {}).get("assigned") for s in self.cfg.satellites) \
                    or len(self.cfg.robots) < len(self.cfg.satellites)
                if busy and all(r["commands_accepted"] > 0 for r in st["robots"].values()):
                    return st
            except Exception as exc:  # not up yet
                last = exc
            time.sleep(0.5)
        raise TimeoutError(f"the service did not serve every robot within {timeout:.0f} s ({last})")

    def kill(self, name: str) -> None:
        p = self.procs[name]
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)

    def stop(self) -> dict[str, int]:
        """SIGTERM every process, the host first (so it does not try to reassign robots of
        satellites that are only shutting down); each one's exit code. :attr:`stop_s` holds how long
        each took from its signal to its exit (s): the satellites and robots stop after their host
        is gone, as they must whatever state their router is in."""
        codes: dict[str, int] = {}
        self.stop_s = {}
        sent: dict[str, float] = {}

        def signal_(name: str, p: subprocess.Popen) -> None:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                    sent[name] = time.monotonic()
                except ProcessLookupError:
                    pass

        def reap(name: str, p: subprocess.Popen) -> None:
            try:
                codes[name] = p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                codes[name] = p.wait(5)
            if name in sent:
                self.stop_s[name] = round(time.monotonic() - sent[name], 2)

        host = self.procs.get("host")
        if host is not None:
            signal_("host", host)
            reap("host", host)
        others = {name: p for name, p in self.procs.items() if name != "host"}
        for name, p in others.items():
            signal_(name, p)
        for name, p in others.items():
            reap(name, p)
        return codes


def with_fresh_keys(config: str | Path, workdir: Path) -> Path:
    """A copy of ``config`` in ``workdir`` whose users' secrets are new random keys in
    ``workdir/keys`` (0600), unless it names its own (inline users or a keys_dir): the demo's
    secrets are made at its start, never committed."""
    import yaml

    from vista_core.deploy.config import generate_keys, load_deploy_config

    cfg = load_deploy_config(config)
    if cfg.security.users or cfg.security.keys_dir or not cfg.security.enabled:
        return Path(config)
    raw = yaml.safe_load(Path(config).read_text()) or {}
    keys = workdir / "keys"
    generate_keys(cfg, keys)
    raw.setdefault("security", {})["keys_dir"] = str(keys)
    raw["model"] = cfg.model  # resolved against the original's folder
    out = workdir / "deploy.yaml"
    out.write_text(yaml.safe_dump(raw, sort_keys=False))
    return out


def run_demo(seconds: float, config: str | None = None, logdir: str | None = None) -> dict[str, Any]:
    from vista_core.deploy.config import private_dir, state_dir

    # fresh keys for every run, in the state folder (0700), never in a work tree
    work = private_dir(logdir or state_dir() / f"deploy-demo-{os.getpid()}", "the demo's folder")
    svc = Service(with_fresh_keys(config or DEMO_CONFIG, work), work)
    svc.start()
    try:
        before = svc.wait_until_serving()
        t0 = time.time()
        time.sleep(seconds)
        after = svc.status()
        window = time.time() - t0
    finally:
        codes = svc.stop()
        shutil.rmtree(work / "keys", ignore_errors=True)  # this run's secrets go with it
    robots = robot_summary(after)
    for rid, r in robots.items():
        r["control_hz"] = round((after["robots"][rid]["commands_sent"] - before["robots"][rid]["commands_sent"]) / window, 2)
    return {"seconds": round(window, 2), "robots": robots,
            "satellites": {s: {"assigned": v.get("assigned"), "mean_batch": v.get("mean_batch"),
                               "inference_ms_p50": v.get("inference_ms_p50")} for s, v in after["satellites"].items()},
            "exit_codes": codes, "stop_s": svc.stop_s, "logs": str(svc.logdir)}
