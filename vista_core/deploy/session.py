"""Zenoh sessions of the service: the host's router and the clients that connect to it.

Topology: the host runs a Zenoh **router** listening on the configured endpoints (loopback by
default); every other node (robot, satellite, the host's own logic, ``vista deploy status``)
opens a **client** session to it. Multicast and gossip scouting are off, so nodes meet only
through the configured endpoints.

Security (:class:`Security`):

* **authentication**: user/password (Zenoh ``transport/auth/usrpwd``); the router holds the
  credentials dictionary (``user:password`` lines) and refuses links that do not present a pair
  from it. TLS (``tls/...`` endpoints with certificates) can be layered on through
  ``extra_config``.
* **access control** (Zenoh ``access_control`` on the router): **deny by default**, and per user
  exactly what its role needs (:data:`GRANTS`, the README's table): the host commands robots,
  configures satellites, announces models and serves the status; robot R's user publishes R's
  observations and health, serves R's command queryable and declares R's token, and receives
  queries on R's command key alone; satellite S's user reads observations and model
  announcements and publishes on S's own keys; an operator reads the status. Rules name exact
  keys (``{id}`` the node's own) and Zenoh matches a rule only when it includes the message's key,
  so a wildcard (``vista/robots/*/cmd``, ``vista/**``) never reaches further than the exact key
  would. So the host knows who sent a chunk from the key it arrived on, a robot executes only
  the host's commands, and a satellite takes configuration and models from the host alone.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

@dataclass(frozen=True)
class Grant:
    """One thing a role may do: ``messages`` on ``keys`` in one direction (``ingress``: what the
    node sends; ``egress``: what the router delivers to it). ``{id}`` in a key is the node's own id.
    A rule matches a message only when its key expression *includes* the message's (Zenoh's
    rule), so ``vista/robots/{id}/obs`` never admits ``vista/robots/*/obs`` or ``vista/**``."""

    role: str
    flow: str
    messages: tuple[str, ...]
    keys: tuple[str, ...]
    why: str


#: Everything each role may do; the router denies the rest (``default_permission: deny``).
#: Roles: ``host`` (the service's host user), ``robot`` (robot ``{id}``'s user), ``satellite``
#: (satellite ``{id}``'s user), ``operator`` (reads the status, nothing else).
GRANTS: tuple[Grant, ...] = (
    # the host: commands robots, configures satellites, announces models, answers its status
    Grant("host", "ingress", ("query",), ("vista/robots/*/cmd", "vista/satellites/*/config", "vista/host/status"),
          "command robots, configure satellites, ask its own status"),
    Grant("host", "egress", ("reply",), ("vista/robots/*/cmd", "vista/satellites/*/config", "vista/host/status"),
          "their replies"),
    Grant("host", "ingress", ("put",), ("vista/models/published",), "announce a published model"),
    Grant("host", "ingress", ("declare_queryable", "reply"), ("vista/host/status",), "serve the status"),
    Grant("host", "egress", ("query",), ("vista/host/status",), "status queries"),
    Grant("host", "ingress", ("declare_subscriber",), ("vista/satellites/*/chunks/*", "vista/health/*/*", "vista/robots/*/obs"),
          "read chunks, health and observations"),
    Grant("host", "egress", ("put",), ("vista/satellites/*/chunks/*", "vista/health/*/*", "vista/robots/*/obs"),
          "what it reads"),
    Grant("host", "ingress", ("declare_liveliness_subscriber", "liveliness_query"), ("vista/alive/*/*",), "see nodes come and go"),
    Grant("host", "egress", ("liveliness_token",), ("vista/alive/*/*",), "their tokens"),
    # robot {id}: its observations and health out, its commands in (from the host only)
    Grant("robot", "ingress", ("put",), ("vista/robots/{id}/obs", "vista/health/robots/{id}"), "publish its observations and health"),
    Grant("robot", "egress", ("declare_subscriber",), ("vista/robots/{id}/obs", "vista/health/robots/{id}"),
          "learn who reads them (a publisher's matching)"),
    Grant("robot", "ingress", ("declare_queryable", "reply"), ("vista/robots/{id}/cmd",), "serve its command queryable"),
    Grant("robot", "egress", ("query",), ("vista/robots/{id}/cmd",), "commands (sent by the host alone)"),
    Grant("robot", "ingress", ("liveliness_token",), ("vista/alive/robots/{id}",), "say it is alive"),
    # satellite {id}: every robot's observations and the model announcements in, its own chunks out
    Grant("satellite", "ingress", ("declare_subscriber",), ("vista/robots/*/obs", "vista/models/published"),
          "read the observations of the robots it is given, and model announcements"),
    Grant("satellite", "egress", ("put",), ("vista/robots/*/obs", "vista/models/published"), "what it reads"),
    Grant("satellite", "ingress", ("put",), ("vista/satellites/{id}/chunks/*", "vista/health/satellites/{id}"),
          "publish its chunks and health"),
    Grant("satellite", "egress", ("declare_subscriber",), ("vista/satellites/{id}/chunks/*", "vista/health/satellites/{id}"),
          "learn who reads them"),
    Grant("satellite", "ingress", ("declare_queryable", "reply"), ("vista/satellites/{id}/config",), "serve its config queryable"),
    Grant("satellite", "egress", ("query",), ("vista/satellites/{id}/config",), "its configuration (sent by the host alone)"),
    Grant("satellite", "ingress", ("liveliness_token",), ("vista/alive/satellites/{id}",), "say it is alive"),
    # the operator: the status and nothing else
    Grant("operator", "ingress", ("query",), ("vista/host/status",), "ask the status"),
    Grant("operator", "egress", ("reply",), ("vista/host/status",), "its answer"),
)


def grants_table() -> str:
    """:data:`GRANTS` as a Markdown table (the README's, made from the same rules the router gets)."""
    lines = ["| role | direction | may | on | for |", "|---|---|---|---|---|"]
    for g in GRANTS:
        flow = "sends" if g.flow == "ingress" else "receives"
        lines.append(f"| {g.role} | {flow} | {', '.join(g.messages)} | {', '.join(f'`{k}`' for k in g.keys)} | {g.why} |")
    return "\n".join(lines)


@dataclass
class Credentials:
    user: str
    password: str


@dataclass
class Security:
    """Users of the service (``users``: user -> password) and which of them is the host."""

    users: dict[str, str] = field(default_factory=dict)
    host_user: str = "host"
    robots: dict[str, str] = field(default_factory=dict)      # robot id -> the user that speaks for it
    satellites: dict[str, str] = field(default_factory=dict)  # satellite id -> its user
    operators: set[str] = field(default_factory=set)          # users that may read the host's status only

    def acl(self) -> dict[str, Any] | None:
        """The router's ``access_control`` section: deny by default, :data:`GRANTS` per user (the
        host's, each robot's and satellite's with ``{id}`` its own id, each operator's). A user
        who is in no role may do nothing. None when there are no users (no authentication)."""
        if not self.enabled:
            return None
        rules: list[dict[str, Any]] = []
        subjects: list[dict[str, Any]] = []
        policies: list[dict[str, Any]] = []

        def give(role: str, user: str, node: str, tag: str) -> None:
            ids = []
            for k, g in enumerate(x for x in GRANTS if x.role == role):
                rid = f"{tag}-{k}"
                rules.append({"id": rid, "messages": list(g.messages), "flows": [g.flow], "permission": "allow",
                              "key_exprs": [key.replace("{id}", node) for key in g.keys]})
                ids.append(rid)
            subjects.append({"id": f"{tag}-user", "usernames": [user]})
            policies.append({"rules": ids, "subjects": [f"{tag}-user"]})

        give("host", self.host_user, "", "host")
        for rid, user in sorted(self.robots.items()):
            give("robot", user, rid, f"robot-{rid}")
        for sid, user in sorted(self.satellites.items()):
            give("satellite", user, sid, f"satellite-{sid}")
        for k, user in enumerate(sorted(self.operators)):
            give("operator", user, "", f"operator-{k}")
        return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}

    @property
    def enabled(self) -> bool:
        return bool(self.users)

    def credentials(self, user: str) -> Credentials | None:
        if not self.enabled:
            return None
        if user not in self.users:
            raise KeyError(f"no credentials for user {user!r}")
        return Credentials(user, self.users[user])


def _base(mode: str, scouting: bool = False) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(scouting))
    c.insert_json5("scouting/gossip/enabled", "false")
    return c


def router_config(listen: list[str], security: Security, dictionary_file: str | Path | None,
                  extra: dict[str, Any] | None = None) -> zenoh.Config:
    """The router's configuration; with security, ``dictionary_file`` must hold the users' secrets
    (:func:`write_dictionary`) when the router opens."""
    c = _base("router")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    if security.enabled:
        if dictionary_file is None:
            raise ValueError("a router with users needs their dictionary file")
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": security.host_user, "password": security.users[security.host_user],
                                                            "dictionary_file": str(dictionary_file)}))
        acl = security.acl()
        if acl is not None:
            c.insert_json5("access_control", json.dumps(acl))
    for k, v in (extra or {}).items():
        c.insert_json5(k, json.dumps(v))
    return c


def client_config(connect: list[str], creds: Credentials | None, extra: dict[str, Any] | None = None) -> zenoh.Config:
    c = _base("client")
    c.insert_json5("connect/endpoints", json.dumps(connect))
    if creds is not None:
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": creds.user, "password": creds.password}))
    for k, v in (extra or {}).items():
        c.insert_json5(k, json.dumps(v))
    return c


def open_client(connect: list[str], creds: Credentials | None, extra: dict[str, Any] | None = None,
                timeout_s: float | None = None) -> zenoh.Session:
    """A client session to the router (raises ``zenoh.ZError`` when the router refuses the link);
    ``timeout_s`` bounds the handshake (Zenoh's default is 10 s)."""
    zenoh.init_log_from_env_or("error")
    if timeout_s is not None:
        extra = {**(extra or {}), "transport/unicast/open_timeout": max(1, int(timeout_s * 1000))}
    return zenoh.open(client_config(connect, creds, extra))


def why_unreachable(connect: list[str], ca: str | None, user: str | None, timeout_s: float = 1.0) -> str:
    """Why a client could not open a session, found by trying each step Zenoh's one error hides:
    the TCP connection, the TLS handshake against ``ca``, then (both fine) the router's refusal of
    the identity."""
    import socket
    import ssl

    reasons = []
    for ep in connect:
        proto, _, addr = ep.partition("/")
        host, _, port = addr.rpartition(":")
        host = host.strip("[]")
        try:
            sock = socket.create_connection((host, int(port)), timeout=timeout_s)
        except ConnectionRefusedError:
            reasons.append(f"nothing listens at {ep} (is `vista deploy up` running?)")
            continue
        except (OSError, ValueError) as exc:
            reasons.append(f"cannot reach {ep}: {getattr(exc, 'strerror', None) or exc}")
            continue
        with sock:
            if proto == "tls":
                ctx = ssl.create_default_context(cafile=ca) if ca else ssl.create_default_context()
                try:
                    with ctx.wrap_socket(sock, server_hostname=host) as tls:
                        tls.do_handshake()
                except ssl.SSLCertVerificationError as exc:
                    reasons.append(f"the TLS handshake with {ep} failed: {exc.verify_message} (is tls.ca the CA that signed "
                                   "the router's certificate?)")
                    continue
                except (ssl.SSLError, OSError) as exc:
                    reasons.append(f"the TLS handshake with {ep} failed: {exc}")
                    continue
        reasons.append(f"{ep} did not accept a session as user {user!r} (a wrong key, an identity the deployment does "
                       "not know, or no Zenoh router there)")
    return "; ".join(reasons) or "no endpoint to connect to"


def write_dictionary(security: Security, folder: str | Path) -> Path:
    """The users' ``user:password`` lines in a new file of its own in ``folder`` (0600, a unique
    name, so two hosts never share one). Every user name and secret is one token (checked when the
    configuration was read), so no line can add another user."""
    for u, p in security.users.items():
        if any(ch in u + p for ch in ":\n\r \t"):
            raise ValueError(f"user {u!r}: a user name or secret with ':' or whitespace")
    fd, name = tempfile.mkstemp(prefix="zenoh-users-", suffix=".txt", dir=str(folder))
    with os.fdopen(fd, "w") as fh:  # mkstemp made it 0600
        fh.write("".join(f"{u}:{p}\n" for u, p in security.users.items()))
    return Path(name)


def open_router(listen: list[str], security: Security, workdir: str | Path, extra: dict[str, Any] | None = None) -> zenoh.Session:
    """The router, its users' secrets on disk only while it opens (Zenoh reads them once): the
    dictionary file is written to ``workdir`` (a private folder) and removed again."""
    zenoh.init_log_from_env_or("error")
    if not security.enabled:
        return zenoh.open(router_config(listen, security, None, extra))
    path = write_dictionary(security, workdir)
    try:
        return zenoh.open(router_config(listen, security, path, extra))
    finally:
        path.unlink(missing_ok=True)


def payload_bytes(p: Any) -> bytes:
    """A sample's / query's payload as bytes (b"" when absent)."""
    return bytes(p.to_bytes()) if p is not None else b""
