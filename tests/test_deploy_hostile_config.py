"""Operator mistakes in a deployment's configuration and files: each refused in one line with exit 2
before anything starts (key files others may read, a key file that adds a user, TLS sections that
would run plain TCP, certificates that do not match, have expired or were signed by another CA,
secrets aimed into a git work tree), and a status query that honours its --timeout."""

from __future__ import annotations

import datetime
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from vista_core.deploy.config import DeployConfig, generate_keys, load_deploy_config
from vista_core.deploy.tls import make_certificates

VISTA = str(Path(sys.executable).parent / "vista")
REPO = Path(__file__).resolve().parents[1]


def vista(*args, timeout=60):
    return subprocess.run([VISTA, *map(str, args)], capture_output=True, text=True, timeout=timeout)


def one_line(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-500:], proc.stderr[-2000:])
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in proc.stderr, proc.stderr


def fleet_config(tmp_path: Path, port: int = 7447, **over) -> Path:
    ep = f"tcp/127.0.0.1:{port}"
    cfg = {"listen": [ep], "connect": [ep], "security": {"keys_dir": "keys"},
           "robots": [{"id": "r1", "embodiment": "rm75", "sim": "echo"}], "satellites": [{"id": "s1"}],
           "model": {"kind": "scripted"}, "workdir": str(tmp_path / "work"), **over}
    if not (tmp_path / "keys").exists():  # the fleet's keys, made from a valid config of the same users
        generate_keys(DeployConfig.model_validate({k: v for k, v in cfg.items() if k in ("robots", "satellites")}), tmp_path / "keys")
    path = tmp_path / "deploy.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_deploy_hostile_key_files_others_may_read_are_refused(tmp_path):
    path = fleet_config(tmp_path)
    key = tmp_path / "keys" / "robot-r1.key"
    key.chmod(0o644)
    one_line(vista("deploy", "robot-sim", "--config", path, "--id", "r1"), "mode 0644", "chmod 600")
    one_line(vista("deploy", "up", path), "mode 0644")  # the host reads every key


def test_deploy_hostile_a_missing_model_file_is_named_in_one_line(tmp_path):
    path = fleet_config(tmp_path, model="no-such-policy.yaml")
    one_line(vista("deploy", "up", path), f"{tmp_path / 'no-such-policy.yaml'}: No such file or directory")


def test_deploy_hostile_a_key_file_cannot_add_a_user(tmp_path):
    path = fleet_config(tmp_path)
    key = tmp_path / "keys" / "robot-r1.key"
    key.write_text("abc\nmallory:pw\n")
    one_line(vista("deploy", "up", path), "not one token")
    with pytest.raises(ValueError, match="not one token"):
        DeployConfig.model_validate({"robots": [], "satellites": [], "security": {"users": {"host": {"password": "a:b"}}}}) \
            .security_model()


def test_deploy_hostile_tls_sections_that_would_run_plain_tcp_are_refused(tmp_path):
    certs = make_certificates(tmp_path / "tls")
    tls = {"ca": str(certs["ca"]), "cert": str(certs["cert"]), "key": str(certs["key"])}
    one_line(vista("deploy", "up", fleet_config(tmp_path, tls=tls)), "is not TLS", "tls/HOST:PORT")
    both = fleet_config(tmp_path, tls=tls, listen=["tls/localhost:7447", "tcp/127.0.0.1:7448"], connect=["tls/localhost:7447"])
    one_line(vista("deploy", "up", both), "tcp/127.0.0.1:7448 is not TLS", "allow_plain_endpoints")
    allowed = yaml.safe_load(both.read_text())
    allowed["tls"]["allow_plain_endpoints"] = True
    assert load_deploy_config(_write(tmp_path / "allowed.yaml", allowed)).tls.allow_plain_endpoints  # said explicitly: taken
    no_tls = fleet_config(tmp_path, listen=["tls/localhost:7447"], connect=["tls/localhost:7447"])
    one_line(vista("deploy", "up", no_tls), "need a tls: section")


def _write(path: Path, cfg: dict) -> Path:
    path.write_text(yaml.safe_dump(cfg))
    return path


def tls_fleet(tmp_path: Path, tls: dict) -> Path:
    return fleet_config(tmp_path, tls=tls, listen=["tls/localhost:7447"], connect=["tls/localhost:7447"])


def test_deploy_hostile_bad_router_certificates_are_refused_with_the_reason(tmp_path):
    a, b = make_certificates(tmp_path / "a"), make_certificates(tmp_path / "b")
    old = make_certificates(tmp_path / "old", valid_from=datetime.datetime(2020, 1, 1, tzinfo=datetime.timezone.utc), days=365)
    good = {"ca": str(a["ca"]), "cert": str(a["cert"]), "key": str(a["key"])}
    one_line(vista("deploy", "up", tls_fleet(tmp_path, {**good, "key": str(b["key"])})), "does not belong to tls.key")
    one_line(vista("deploy", "up", tls_fleet(tmp_path, {**good, "ca": str(b["ca"])})), "was not signed by tls.ca")
    one_line(vista("deploy", "up", tls_fleet(tmp_path, {"ca": str(old["ca"]), "cert": str(old["cert"]), "key": str(old["key"])})),
             "expired on 2020-12-31", "valid 2020-01-01 to 2020-12-31")
    Path(a["key"]).chmod(0o644)
    one_line(vista("deploy", "up", tls_fleet(tmp_path, good)), "tls.key", "mode 0644")
    one_line(vista("deploy", "status", "--config", tls_fleet(tmp_path, {**good, "ca": str(tmp_path / "missing.pem")})),
             "missing.pem does not exist")


def test_deploy_hostile_secrets_are_never_written_into_a_work_tree(tmp_path):
    inside = REPO / ".vista-deploy"
    one_line(vista("deploy", "up", fleet_config(tmp_path, workdir=str(inside))), "inside the git work tree")
    one_line(vista("deploy", "keys", fleet_config(tmp_path), "--out", REPO / ".vista-deploy" / "keys"), "inside the git work tree")
    assert not inside.exists()
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.splitlines()
    assert not [f for f in tracked if f.endswith((".key", ".pem")) or "zenoh-users" in f or f.startswith(".vista-deploy")], tracked
    assert ".vista-deploy/" in (REPO / ".gitignore").read_text()


@pytest.mark.serial  # times the command
def test_deploy_hostile_status_honours_its_timeout_against_a_silent_listener(tmp_path):
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(16)
    port = server.getsockname()[1]
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:  # accepts and never says a word
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])
            except OSError:
                pass

    threading.Thread(target=accept, daemon=True).start()
    try:
        t0 = time.monotonic()
        proc = vista("deploy", "status", "--config", fleet_config(tmp_path, port=port), "--timeout", "1")
        took = time.monotonic() - t0
    finally:
        stop.set()
        for s in held:
            s.close()
        server.close()
    one_line(proc, f"127.0.0.1:{port}")
    assert took < 6.0, took  # 1 s for the handshake and the check, plus the command's start (was 10.7 s)


def test_deploy_hostile_a_node_started_before_its_host_says_so_in_one_line(tmp_path, free_port):
    path = fleet_config(tmp_path, port=free_port())
    one_line(vista("deploy", "robot-sim", "--config", path, "--id", "r1"), "cannot connect", "nothing listens")
    one_line(vista("deploy", "satellite", "--config", path, "--id", "s1"), "cannot connect", "nothing listens")
    one_line(vista("deploy", "status", "--config", path), "nothing listens")
