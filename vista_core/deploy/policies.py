"""Policies a satellite can run, built from the YAML model config.

``kind: vista`` — a VISTA checkpoint (:class:`~vista_core.learn.policy.VistaPolicy`):
``checkpoint`` a folder, or ``registry`` + ``name`` (+ ``version``: ``published`` (default),
``latest`` or N); ``device`` (cpu / cuda), ``num_steps`` (Euler steps, default the model's), and
``follow_published`` (default true: reload when a new version of ``name`` is published),
``chunk_size`` (use the first steps of the model's H) and ``cameras`` (which observation images,
in the model's order; default: sorted names, ``left_wrist`` then ``right_wrist``).
The observation's state (per arm xyz, quaternion xyzw, gripper) and its two wrist images go in;
the chunk's H steps come out as per-arm poses and gripper widths.

``kind: scripted`` — a deterministic motion for bring-up and tests: each arm circles (radius
``radius_m``, period ``period_s``) around the first pose the satellite saw, the gripper opens and
closes; the target is a function of absolute time, so overlapping chunks agree.
``kind: hold`` — the dummy policy: every step is the observed pose (``latency_ms`` of simulated
inference). Both take ``chunk_size`` (H) and ``dt_s`` comes from each robot's control rate.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Protocol, Sequence

import numpy as np

from vista_core.deploy.protocol import Observation


def split_state(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """UMI state (8 A,) -> poses (A, 7), gripper (A,)."""
    s = np.asarray(state, dtype=np.float64).reshape(-1, 8)
    return s[:, :7], s[:, 7]


class DeployPolicy(Protocol):
    version: str
    chunk_size: int

    def infer(self, observations: Sequence[Observation], dts: Sequence[float]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per observation: (poses (H, A, 7), gripper (H, A)) for steps at obs.t + k dt."""
        ...


class HoldPolicy:
    def __init__(self, chunk_size: int = 20, latency_ms: float = 0.0, version: str = "hold"):
        self.chunk_size, self.latency_ms, self.version = chunk_size, latency_ms, version

    def infer(self, observations, dts):
        if self.latency_ms:
            time.sleep(self.latency_ms / 1000.0)
        out = []
        for o in observations:
            poses, grip = split_state(o.state)
            out.append((np.repeat(poses[None], self.chunk_size, 0), np.repeat(grip[None], self.chunk_size, 0)))
        return out


class ScriptedPolicy:
    def __init__(self, chunk_size: int = 20, radius_m: float = 0.02, period_s: float = 4.0, version: str = "scripted"):
        self.chunk_size, self.radius, self.omega, self.version = chunk_size, radius_m, 2 * np.pi / period_s, version
        self.centers: dict[str, np.ndarray] = {}

    def infer(self, observations, dts):
        out = []
        for o, dt in zip(observations, dts):
            poses, _ = split_state(o.state)
            center = self.centers.setdefault(o.robot_id, poses[:, :3].copy())
            t = o.t_ns / 1e9 + dt * np.arange(self.chunk_size)
            ph = (self.omega * t)[:, None]
            chunk = np.repeat(poses[None], self.chunk_size, 0)
            chunk[:, :, 0] = center[None, :, 0] + self.radius * (np.cos(ph) - 1.0)
            chunk[:, :, 1] = center[None, :, 1] + self.radius * np.sin(ph)
            chunk[:, :, 2] = center[None, :, 2]
            grip = np.repeat((0.04 + 0.02 * np.sin(ph)), poses.shape[0], axis=1)
            out.append((chunk, grip))
        return out


class VistaChunkPolicy:
    """A VISTA checkpoint behind the satellite's policy interface."""

    def __init__(self, checkpoint: str | Path, device: str = "cpu", num_steps: int | None = None, version: str | None = None,
                 chunk_size: int | None = None, cameras: list[str] | None = None):
        from vista_core.learn.policy import VistaPolicy

        self.policy = VistaPolicy(checkpoint, device=device, num_steps=num_steps)
        self.chunk_size = min(chunk_size or self.policy.horizon, self.policy.horizon)
        self.cameras = cameras
        self.version = version or self.policy.version
        self.checkpoint = str(checkpoint)

    def infer(self, observations, dts):
        def images(o):
            keys = self.cameras or sorted(o.images)
            missing = [k for k in keys if k not in o.images]
            if missing:
                raise ValueError(f"{o.robot_id}: observation has no camera {missing} (has {sorted(o.images)})")
            return [o.images[k] for k in keys]

        obs = [{"images": images(o), "state": o.state, "task": o.task} for o in observations]
        chunks = [c[: self.chunk_size] for c in self.policy.infer(obs)]
        out = []
        for c in chunks:
            c = c.reshape(c.shape[0], -1, 8)
            poses = c[:, :, :7].copy()
            poses[:, :, 3:] /= np.maximum(np.linalg.norm(poses[:, :, 3:], axis=2, keepdims=True), 1e-9)
            out.append((poses, c[:, :, 7].copy()))
        return out


def resolve_checkpoint(model: dict[str, Any]) -> tuple[str, str]:
    """(checkpoint folder, version label) for a ``kind: vista`` model config."""
    if model.get("checkpoint"):
        return str(model["checkpoint"]), str(model.get("version") or Path(model["checkpoint"]).name)
    from vista_core.learn.checkpoint import Registry

    reg, name = model.get("registry"), model.get("name")
    if not reg or not name:
        raise ValueError("model kind 'vista' needs 'checkpoint', or 'registry' and 'name'")
    which = str(model.get("version", "published"))
    spec = f"{name}@{which if which in ('published', 'latest') else 'v' + which.lstrip('v')}"
    path = Registry(reg).resolve(spec, name)
    return str(path), f"{name}@{path.name}"


def build_policy(model: dict[str, Any]) -> DeployPolicy:
    kind = model.get("kind", "scripted")
    h = int(model.get("chunk_size", 20))
    if kind == "scripted":
        return ScriptedPolicy(h, float(model.get("radius_m", 0.02)), float(model.get("period_s", 4.0)), str(model.get("version", "scripted")))
    if kind == "hold":
        return HoldPolicy(h, float(model.get("latency_ms", 0.0)), str(model.get("version", "hold")))
    if kind == "vista":
        path, version = resolve_checkpoint(model)
        return VistaChunkPolicy(path, device=str(model.get("device", "cpu")), num_steps=model.get("num_steps"), version=version,
                                chunk_size=model.get("chunk_size"), cameras=model.get("cameras"))
    raise ValueError(f"unknown policy kind {kind!r} (vista, scripted, hold)")
