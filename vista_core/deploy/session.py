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
* **access control** (Zenoh ``access_control`` on the router, default allow, deny rules at
  ingress, so a message a user may not send is dropped before anyone sees it):
  only ``host_user`` may command robots (``vista/robots/*/cmd`` queries), configure satellites,
  announce models and answer ``vista/host/**``. Each robot's user alone (and the host) may
  publish that robot's observations and health, declare its command queryable and its
  liveliness token (``vista/robots/<id>/**``, ``vista/health/robots/<id>``,
  ``vista/alive/robots/<id>``); each satellite's user alone may do so on its own keys
  (``vista/satellites/<id>/**`` -- its action chunks and config queryable --,
  ``vista/health/satellites/<id>``, ``vista/alive/satellites/<id>``). So the host knows who sent
  a chunk from the key it arrived on: the router authenticated the sender.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

HOST_ONLY = [("host-only-query", ["query", "put"], ["vista/robots/*/cmd", "vista/satellites/*/config"]),
             ("host-only-put", ["put"], ["vista/models/published"]),
             ("host-only-status", ["put", "declare_queryable", "reply", "liveliness_token"], ["vista/host/**"])]
#: what a node does on its own keys: publish, answer queries, declare its liveliness
SPEAK = ["put", "declare_queryable", "reply", "liveliness_token"]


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
    dictionary_file: str | None = None  # written by :func:`router_config` when users are given inline

    def acl(self) -> dict[str, Any] | None:
        """The router's ``access_control`` section (None when every user is the host)."""
        everyone = set(self.users)
        rules, subjects, policies = [], [], []

        def deny(rule_id: str, messages: list[str], keys: list[str], allowed: set[str]) -> None:
            banned = sorted(everyone - allowed - {self.host_user})
            if banned:
                rules.append({"id": rule_id, "messages": messages, "flows": ["ingress"], "permission": "deny", "key_exprs": keys})
                subjects.append({"id": f"{rule_id}-subjects", "usernames": banned})
                policies.append({"rules": [rule_id], "subjects": [f"{rule_id}-subjects"]})

        for rule_id, messages, keys in HOST_ONLY:
            deny(rule_id, messages, keys, set())
        for rid, user in sorted(self.robots.items()):  # a robot's keys: its own user only
            deny(f"robot-{rid}", SPEAK, [f"vista/robots/{rid}/**", f"vista/health/robots/{rid}", f"vista/alive/robots/{rid}"], {user})
        for sid, user in sorted(self.satellites.items()):  # a satellite's keys: its own user only
            deny(f"satellite-{sid}", SPEAK, [f"vista/satellites/{sid}/**", f"vista/health/satellites/{sid}",
                                             f"vista/alive/satellites/{sid}"], {user})
        # robots and satellites the configuration does not know: only satellite users may stand up as
        # one (the host ignores them anyway), only robot users as a robot
        deny("satellite-keys", SPEAK, ["vista/satellites/**", "vista/health/satellites/*", "vista/alive/satellites/*"],
             set(self.satellites.values()))
        deny("robot-keys", SPEAK, ["vista/robots/**", "vista/health/robots/*", "vista/alive/robots/*"], set(self.robots.values()))
        if not rules:
            return None
        return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects, "policies": policies}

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


def router_config(listen: list[str], security: Security, workdir: str | Path, extra: dict[str, Any] | None = None) -> zenoh.Config:
    c = _base("router")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    if security.enabled:
        path = Path(security.dictionary_file or Path(workdir) / "zenoh-users.txt")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(f"{u}:{p}\n" for u, p in security.users.items()))
        path.chmod(0o600)
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": security.host_user, "password": security.users[security.host_user],
                                                            "dictionary_file": str(path)}))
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


def open_client(connect: list[str], creds: Credentials | None, extra: dict[str, Any] | None = None) -> zenoh.Session:
    """A client session to the router (raises ``zenoh.ZError`` when the router refuses the link)."""
    zenoh.init_log_from_env_or("error")
    return zenoh.open(client_config(connect, creds, extra))


def open_router(listen: list[str], security: Security, workdir: str | Path, extra: dict[str, Any] | None = None) -> zenoh.Session:
    zenoh.init_log_from_env_or("error")
    return zenoh.open(router_config(listen, security, workdir, extra))


def payload_bytes(p: Any) -> bytes:
    """A sample's / query's payload as bytes (b"" when absent)."""
    return bytes(p.to_bytes()) if p is not None else b""
