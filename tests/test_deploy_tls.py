"""TLS plus authentication on the router: certificates from a local CA made by `vista deploy
certs`; a verified client with the right password gets the host's status; a plain-TCP client,
a client that trusts another CA, and a verified client with a wrong password are refused."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from vista_core.deploy.config import DeployConfig
from vista_core.deploy.host import Host, query_status
from vista_core.deploy.session import Credentials, open_client
from vista_core.deploy.tls import make_certificates


def test_deploy_hostile_tls_refuses_plain_and_untrusted_clients(tmp_path, free_port):
    vista = str(Path(sys.executable).parent / "vista")
    made = subprocess.run([vista, "deploy", "certs", "--out", str(tmp_path / "tls")], capture_output=True, text=True, timeout=120)
    assert made.returncode == 0, made.stderr
    assert (tmp_path / "tls" / "router.key").stat().st_mode & 0o777 == 0o600
    port = free_port()
    tls_ep = f"tls/localhost:{port}"
    cfg = DeployConfig.model_validate({
        "listen": [tls_ep], "connect": [tls_ep],
        "security": {"users": {"host": {"password": "h"}, "robot-e1": {"password": "r"}, "satellite-s": {"password": "s"}}},
        "tls": {"ca": str(tmp_path / "tls" / "ca.pem"), "cert": str(tmp_path / "tls" / "router.pem"),
                "key": str(tmp_path / "tls" / "router.key")},
        "robots": [{"id": "e1", "embodiment": "echo", "sim": "echo"}], "satellites": [{"id": "s"}],
        "model": {"kind": "scripted"}, "workdir": str(tmp_path / "work")})
    host = Host(cfg)
    host.start()
    try:
        ok = open_client([tls_ep], Credentials("host", "h"), cfg.client_extra())  # verified, authenticated
        try:
            assert set(query_status(ok, timeout=5.0)["robots"]) == {"e1"}
        finally:
            ok.close()
        with pytest.raises(zenoh.ZError):  # plain TCP to the TLS port
            open_client([f"tcp/127.0.0.1:{port}"], Credentials("host", "h"))
        other = make_certificates(tmp_path / "other")  # a CA the router's certificate is not from
        with pytest.raises(zenoh.ZError):
            open_client([tls_ep], Credentials("host", "h"), {"transport/link/tls": {"root_ca_certificate": str(other["ca"])}})
        with pytest.raises(zenoh.ZError):  # the right CA, the wrong password
            open_client([tls_ep], Credentials("host", "guess"), cfg.client_extra())
        # through `vista deploy status`: each failure says which step failed, not "is the host up?"
        import yaml

        raw = cfg.model_dump(exclude_none=True)
        for ca, password, says in ((str(other["ca"]), "h", "TLS handshake"), (raw["tls"]["ca"], "guess", "did not accept a session")):
            conf = tmp_path / f"status-{password}.yaml"
            conf.write_text(yaml.safe_dump({**raw, "tls": {"ca": ca}, "security": {"users": {**raw["security"]["users"],
                                                                                             "host": {"password": password}}}}))
            p = subprocess.run([vista, "deploy", "status", "--config", str(conf), "--user", "host", "--timeout", "3"],
                               capture_output=True, text=True, timeout=60)
            assert p.returncode == 2 and says in p.stderr and p.stderr.count("\n") == 1, p.stderr
    finally:
        host.stop()


def test_deploy_certificates_pass_strict_x509_verification(tmp_path):
    """The CA and router certificate are RFC 5280-conformant (key identifiers, usages), so a client
    with strict verification -- Python 3.13's default context -- completes the handshake."""
    import socket
    import ssl
    import threading

    paths = make_certificates(tmp_path / "certs")
    server_ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server_ctx.load_cert_chain(paths["cert"], paths["key"])
    client_ctx = ssl.create_default_context(cafile=str(paths["ca"]))
    client_ctx.verify_flags |= ssl.VERIFY_X509_STRICT
    with socket.create_server(("127.0.0.1", 0)) as srv:
        port = srv.getsockname()[1]

        def serve():
            conn, _ = srv.accept()
            try:
                with server_ctx.wrap_socket(conn, server_side=True) as s:
                    s.recv(1)
            except (ssl.SSLError, OSError):
                pass

        t = threading.Thread(target=serve, daemon=True)
        t.start()
        with socket.create_connection(("127.0.0.1", port), timeout=10) as raw:
            with client_ctx.wrap_socket(raw, server_hostname="localhost") as s:
                assert s.version() in ("TLSv1.2", "TLSv1.3")
                s.sendall(b"x")
        t.join(10)
