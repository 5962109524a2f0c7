"""The deployment YAML: endpoints, users, robots, satellites, model, ensembling, timing, safety.

One file describes the whole service; every process reads it and picks its own part
(``vista deploy up CONFIG`` the host, ``vista deploy robot-sim --config CONFIG --id R`` a robot,
``vista deploy satellite --config CONFIG --id S`` a compute node).

Identities: every robot and every satellite is its own Zenoh user (default ``robot-<id>`` and
``satellite-<id>``), so the router's access control can scope each to its own keys. Secrets are never
in the file: each user's password is read from ``security.keys_dir/<user>.key`` (written, random
and mode 0600, by ``vista deploy keys CONFIG --out DIR``), or from ``password_env`` (an
environment variable); an inline ``password`` is accepted for tests. A process resolves only the
secret it needs (a robot its own); the host resolves all of them for the router.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, Field, model_validator

from vista_core.deploy.session import Credentials, Security


class UserConfig(BaseModel):
    password: str | None = None
    password_env: str | None = None

    def resolve(self, user: str) -> str:
        if self.password_env:
            value = os.environ.get(self.password_env)
            if not value:
                raise ValueError(f"user {user!r}: environment variable {self.password_env} is not set")
            return check_secret(value, user, f"${self.password_env}")
        if self.password is None:
            raise ValueError(f"user {user!r} has neither password nor password_env")
        return check_secret(self.password, user, "its password")


KEY_SUFFIX = ".key"
#: a secret is one token of these characters (what `vista deploy keys` writes): no whitespace, no ``:``,
#: so a key file can never add a line (a user) to the router's ``user:password`` dictionary
_TOKEN = re.compile(r"^[A-Za-z0-9._~+/=-]{1,512}$")


def check_private_file(path: Path, what: str) -> None:
    """Refuse a secret file that group or others may read or write (as ssh does)."""
    mode = path.stat().st_mode & 0o777
    if mode & 0o077:
        raise ValueError(f"{what} {path} has mode {mode:04o}: readable by others; `chmod 600 {path}`")


def check_secret(value: str, user: str, where: str) -> str:
    if not _TOKEN.match(value):
        raise ValueError(f"user {user!r}: {where} is not one token of 1-512 characters [A-Za-z0-9._~+/=-] "
                         "(`vista deploy keys` writes such keys)")
    return value


def state_dir() -> Path:
    """Where runtime files with secrets go by default: ``$VISTA_STATE_DIR``, else
    ``$XDG_STATE_HOME/vista``, else ``~/.local/state/vista`` (never a git work tree; mode 0700)."""
    env = os.environ.get("VISTA_STATE_DIR") or (Path(os.environ["XDG_STATE_HOME"]) / "vista" if os.environ.get("XDG_STATE_HOME")
                                                 else Path.home() / ".local" / "state" / "vista")
    return Path(env)


def git_work_tree(path: Path) -> Path | None:
    """The git work tree that holds ``path`` (None when none does)."""
    for p in [path.resolve(), *path.resolve().parents]:
        if (p / ".git").exists():
            return p
    return None


def private_dir(path: str | Path, what: str) -> Path:
    """``path`` made (mode 0700) for secrets, refused inside a git work tree."""
    path = Path(path)
    tree = git_work_tree(path)
    if tree is not None:
        raise ValueError(f"{what} {path} is inside the git work tree {tree}: secrets are never written into a work tree "
                         "(choose a folder outside it)")
    path.mkdir(parents=True, exist_ok=True)
    path.chmod(0o700)
    return path


class SecurityConfig(BaseModel):
    enabled: bool = True
    host_user: str = Field("host", pattern=r"^[A-Za-z0-9_-]{1,64}$")
    operator_user: str | None = Field("operator", pattern=r"^[A-Za-z0-9_-]{1,64}$", description=(
        "an identity that may read the host's status and nothing else (`vista deploy status`); "
        "part of the fleet when its secret is there (keys_dir or users)"))
    users: dict[str, UserConfig] = Field(default_factory=dict, description="per-user password / password_env")
    keys_dir: str | None = Field(None, description=(
        "folder of <user>.key files (vista deploy keys); relative to the config file's folder"))

    def password(self, user: str) -> str:
        """The secret of ``user``: from ``users`` if listed there, else ``keys_dir/<user>.key``."""
        if user in self.users:
            return self.users[user].resolve(user)
        if self.keys_dir:
            path = Path(self.keys_dir) / f"{user}{KEY_SUFFIX}"
            try:
                check_private_file(path, "key file")
                value = path.read_text()
            except FileNotFoundError:
                raise ValueError(f"no credentials for user {user!r}: {path} is missing (generate the fleet's keys with "
                                 f"`vista deploy keys CONFIG --out {self.keys_dir}`)") from None
            except UnicodeDecodeError:
                raise ValueError(f"user {user!r}: {path} is not text") from None
            value = value[:-1] if value.endswith("\n") else value
            if not value:
                raise ValueError(f"user {user!r}: {path} is empty")
            return check_secret(value, user, str(path))
        raise ValueError(f"no credentials for user {user!r}: not in security.users and no security.keys_dir "
                         "(make the fleet's keys with `vista deploy keys CONFIG --out DIR`, then set security.keys_dir: DIR)")

    def security(self, users: set[str]) -> Security:
        """Every user's secret (the host's router needs them all)."""
        if not self.enabled:
            return Security()
        return Security(users={u: self.password(u) for u in sorted(users | {self.host_user})}, host_user=self.host_user)


class TLSConfig(BaseModel):
    """TLS on the service's links (``tls/HOST:PORT`` endpoints; see :mod:`vista_core.deploy.tls`).
    Paths are relative to the config file's folder. With a ``tls:`` section every endpoint must be a
    ``tls/`` one, unless ``allow_plain_endpoints`` says otherwise."""

    ca: str = Field(description="the CA certificate every node verifies the router against (PEM)")
    cert: str | None = Field(None, description="the router's certificate (PEM; the host only)")
    key: str | None = Field(None, description="the router's private key (PEM; the host only)")
    allow_plain_endpoints: bool = Field(False, description=(
        "let the router also listen (and nodes connect) on plain tcp/ endpoints beside tls/ ones: "
        "plain clients are then served unencrypted"))

    def router(self) -> dict[str, Any]:
        if not (self.cert and self.key):
            raise ValueError("tls: the host needs tls.cert and tls.key (vista deploy certs --out DIR makes them)")
        return {"transport/link/tls": {"listen_certificate": self.cert, "listen_private_key": self.key,
                                       "root_ca_certificate": self.ca}}

    def client(self) -> dict[str, Any]:
        return {"transport/link/tls": {"root_ca_certificate": self.ca}}


class SafetyConfig(BaseModel):
    """Limits every robot node enforces on each queued target (robot task frame, metres / radians)."""

    workspace_min: tuple[float, float, float] = (-1.5, -1.5, 0.0)
    workspace_max: tuple[float, float, float] = (1.5, 1.5, 2.0)
    max_step_m: float = Field(0.03, gt=0, description="largest translation between consecutive targets")
    max_step_rad: float = Field(0.15, gt=0, description="largest rotation between consecutive targets")
    gripper_min_m: float = 0.0
    gripper_max_m: float = 0.1


class RobotConfig(BaseModel):
    id: str
    embodiment: str
    sim: Literal["mujoco", "echo"] = Field("mujoco", description="robot-sim: MuJoCo physics, or an echo robot (benchmarks)")
    control_hz: float = Field(20.0, gt=0)
    obs_hz: float = Field(10.0, gt=0)
    image_size: int = Field(64, ge=8)
    task: str = "pick up the cup and place it on the plate"
    user: str | None = Field(None, description="its Zenoh user (default robot-<id>: one identity per robot)")
    queue_max: int = Field(8, ge=1)
    safety: SafetyConfig | None = None


class SatelliteEntry(BaseModel):
    id: str
    user: str | None = Field(None, description="its Zenoh user (default satellite-<id>: one identity per satellite)")
    threads: int | None = Field(None, ge=1, le=1024, description=(
        "CPU threads for inference (torch intra-op); default: this machine's cores shared evenly by the "
        "satellites of this configuration, so satellites started side by side never oversubscribe the CPU"))


class EnsembleConfig(BaseModel):
    mode: Literal["act", "latest"] = "act"
    m: float = Field(0.01, ge=0, description="ACT weight exp(-m i), i = 0 the oldest chunk")


class TimingConfig(BaseModel):
    health_period_s: float = Field(0.25, gt=0)
    health_timeout_s: float = Field(1.5, gt=0, description="a satellite silent this long counts as dead")
    command_timeout_s: float = Field(0.5, gt=0, description="how long the host waits for a robot's reply")
    lead_s: float = Field(0.05, ge=0, description="a command is meant for now + lead")
    stale_s: float = Field(0.25, gt=0, description="a robot drops a command older than this at execution")
    max_chunk_age_s: float = Field(1.0, gt=0, le=600, description=(
        "chunks older than this no longer drive a robot; observations older than this are refused"))
    max_clock_skew_s: float = Field(0.25, gt=0, le=60, description=(
        "how far ahead of a receiver's clock a message may be dated (observations, chunks): the nodes' clocks "
        "must agree to this (NTP/PTP)"))
    queue_target: int = Field(2, ge=1, description="the host skips a tick while a robot's queue is longer")
    startup_wait_s: float = Field(5.0, ge=0, description="how long the first assignment waits for every configured satellite")


class RouterLimits(BaseModel):
    """Bounds on the router's links still in their handshake (not yet authenticated): a flood of
    idle connections must not lock out a node that restarts."""

    accept_pending: int = Field(1000, ge=10, le=100_000, description=(
        "links in their handshake at once; beyond it new links are closed at once (Zenoh's default, 100, "
        "lets 101 idle sockets lock out every new node)"))
    accept_timeout_s: float = Field(2.0, gt=0, le=60, description="how long a link may take to finish its handshake")


class DeployConfig(BaseModel):
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    security: SecurityConfig = Field(default_factory=SecurityConfig)
    tls: TLSConfig | None = Field(None, description="TLS for tls/ endpoints (a CA, the router's certificate and key)")
    robots: list[RobotConfig]
    satellites: list[SatelliteEntry]
    model: dict[str, Any] | str = Field(default_factory=lambda: {"kind": "scripted"},
                                        description="the satellites' model config (mapping or a YAML path)")
    ensemble: EnsembleConfig = Field(default_factory=EnsembleConfig)
    timing: TimingConfig = Field(default_factory=TimingConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    max_batch: int = Field(8, ge=1)
    router: RouterLimits = Field(default_factory=RouterLimits)
    workdir: str | None = Field(None, description=(
        "folder for the host's runtime files (the router's credentials, only while it opens); default the "
        "state folder (state_dir()/deploy); never inside a git work tree"))

    @model_validator(mode="after")
    def _unique(self) -> "DeployConfig":
        for what, ids in (("robot", [r.id for r in self.robots]), ("satellite", [s.id for s in self.satellites])):
            if len(set(ids)) != len(ids):
                raise ValueError(f"{what} ids must be unique: {ids}")
            for i in ids:
                if not re.match(r"^[A-Za-z0-9_-]{1,64}$", i):
                    raise ValueError(f"{what} id {i!r} is not an identifier ([A-Za-z0-9_-], 1-64 characters)")
        for e in [*self.listen, *self.connect]:
            if not re.match(r"^(tcp|tls|udp|quic|unixsock-stream)/", e):
                raise ValueError(f"endpoint {e!r} is not PROTOCOL/ADDRESS (tcp/, tls/, ...)")
        plain = list(dict.fromkeys(e for e in [*self.listen, *self.connect] if not e.startswith(("tls/", "quic/"))))
        if self.tls is not None and plain and not self.tls.allow_plain_endpoints:
            raise ValueError(f"tls: is set but {', '.join(plain)} {'is' if len(plain) == 1 else 'are'} not TLS: use tls/HOST:PORT "
                             "(or set tls.allow_plain_endpoints: true to serve plain clients too)")
        if self.tls is None and any(e.startswith(("tls/", "quic/")) for e in [*self.listen, *self.connect]):
            raise ValueError("tls/ endpoints need a tls: section (ca; cert and key on the host): `vista deploy certs --out DIR`")
        return self

    def robot_user(self, r: RobotConfig) -> str:
        return r.user or f"robot-{r.id}"

    def satellite_user(self, s: SatelliteEntry) -> str:
        return s.user or f"satellite-{s.id}"

    def users(self) -> set[str]:
        """Every user of the fleet: the host, each robot's, each satellite's (and the operator's)."""
        return self.node_users() | ({self.security.operator_user} if self.security.operator_user else set())

    def node_users(self) -> set[str]:
        """The users the service cannot run without: the host, each robot's, each satellite's."""
        return {self.security.host_user} | {self.robot_user(r) for r in self.robots} | {self.satellite_user(s) for s in self.satellites}

    def operator(self) -> str | None:
        """The operator's user when its secret is there (it is optional: a fleet runs without one)."""
        op, sec = self.security.operator_user, self.security
        if not op or not sec.enabled:
            return None
        if op in sec.users or (sec.keys_dir and (Path(sec.keys_dir) / f"{op}{KEY_SUFFIX}").exists()):
            return op
        return None

    def robot(self, rid: str) -> RobotConfig:
        for r in self.robots:
            if r.id == rid:
                return r
        raise KeyError(f"no robot {rid!r} in the deployment config (robots: {', '.join(r.id for r in self.robots)})")

    def satellite(self, sid: str) -> SatelliteEntry:
        for s in self.satellites:
            if s.id == sid:
                return s
        raise KeyError(f"no satellite {sid!r} in the deployment config")

    def policy_config(self, base: Path | None = None) -> dict[str, Any]:
        if isinstance(self.model, dict):
            return dict(self.model)
        p = Path(self.model)
        if not p.is_absolute() and base is not None:
            p = base / p
        return dict(yaml.safe_load(p.read_text()) or {})

    def security_model(self) -> Security:
        """Users, passwords and roles: which user speaks for which robot and satellite."""
        op = self.operator()
        sec = self.security.security(self.node_users() | ({op} if op else set()))
        if sec.enabled:
            sec.robots = {r.id: self.robot_user(r) for r in self.robots}
            sec.satellites = {s.id: self.satellite_user(s) for s in self.satellites}
            sec.operators = {op} if op else set()
        return sec

    def router_extra(self) -> dict[str, Any] | None:
        """Zenoh settings of the router beyond endpoints and security (TLS, handshake bounds)."""
        return {**(self.tls.router() if self.tls else {}), "transport/unicast/accept_pending": self.router.accept_pending,
                "transport/unicast/accept_timeout": int(self.router.accept_timeout_s * 1000)}

    def runtime_dir(self) -> Path:
        """The host's private runtime folder (0700; refused inside a git work tree)."""
        return private_dir(self.workdir or state_dir() / "deploy", "workdir")

    def client_extra(self) -> dict[str, Any] | None:
        """Zenoh settings of every client session (TLS: the CA to verify the router with)."""
        return self.tls.client() if self.tls else None

    def status_user(self) -> str:
        """Who asks for the status by default: the operator when its secret is there, else the host."""
        return self.operator() or self.security.host_user

    def credentials(self, user: str) -> Credentials | None:
        """One user's credentials (only that user's secret is read)."""
        return Credentials(user, self.security.password(user)) if self.security.enabled else None


def load_deploy_config(path: str | Path) -> DeployConfig:
    raw = yaml.safe_load(Path(path).read_text()) or {}
    cfg = DeployConfig.model_validate(raw)
    base = Path(path).resolve().parent
    if isinstance(cfg.model, str):  # a relative model path is relative to the deployment file
        cfg.model = cfg.policy_config(base)
    if cfg.security.keys_dir and not Path(cfg.security.keys_dir).is_absolute():
        cfg.security.keys_dir = str(base / cfg.security.keys_dir)
    if cfg.tls is not None:
        for name in ("ca", "cert", "key"):
            value = getattr(cfg.tls, name)
            if value and not Path(value).is_absolute():
                setattr(cfg.tls, name, str(base / value))
    return cfg


def generate_keys(cfg: DeployConfig, out: str | Path, *, overwrite: bool = False) -> dict[str, Path]:
    """Write a random secret per user of the fleet to ``out/<user>.key`` (folder 0700, files 0600);
    existing keys are kept unless ``overwrite``. Returns user -> file."""
    import secrets

    out = private_dir(out, "--out")
    files = {}
    for user in sorted(cfg.users()):
        path = out / f"{user}{KEY_SUFFIX}"
        if overwrite or not path.exists():
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(secrets.token_urlsafe(32) + "\n")
        path.chmod(0o600)
        files[user] = path
    return files
