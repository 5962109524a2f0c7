"""Synthetic UMI episodes: seeded, deterministic, written in every supported format.

``synth_episode`` builds a canonical :class:`~vista_core.episode.Episode` (minimum-jerk hand
motions, gripper events, rendered fisheye wrist video); ``write_episodes`` stores episodes with one
of the format writers; ``make_mixed_dataset`` lays out a folder of mixed formats with chosen
faults and returns what the pre-check must find.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from vista_core.episode import NS_PER_S, ArmTrack, CameraStream, Episode, uniform_timestamps_ns
from vista_core.formats import fastumi_hdf5, fastumi_session, lerobot, slam_csv, umi_zarr
from vista_core.synth.faults import EPISODE_FAULTS, FAULTS, FILE_FAULTS
from vista_core.synth.motion import keyframes_end, random_keyframes, sample_keyframes
from vista_core.synth.scene import FisheyeCamera, RenderedFrames, Scene
from vista_core.synth.truth import write_sidecar

WRITERS = ("fastumi_hdf5", "fastumi_hdf5_hands", "fastumi_session", "slam_csv", "umi_zarr", "lerobot_v21", "lerobot_v30",
           "lerobot_umi")
#: formats that hold many episodes in one container
MULTI_EPISODE = ("umi_zarr", "lerobot_v21", "lerobot_v30", "lerobot_umi")
TASKS = ("pick up the cup and place it on the plate", "fold the towel", "put the block in the box",
         "wipe the table with the sponge", "hand the banana from one gripper to the other")


@dataclass(frozen=True)
class SynthConfig:
    """What to generate. ``fps`` Hz, ``image_size`` px (square), ``n_waypoints`` per hand."""

    arms: tuple[str, ...] = ("left", "right")
    fps: float = 30.0
    image_size: int = 96
    n_waypoints: int = 3
    fov_deg: float = 190.0


def synth_episode(seed: int, config: SynthConfig = SynthConfig(), episode_id: str | None = None) -> Episode:
    """One clean episode from ``seed`` (same seed, same episode, bit for bit)."""
    rng = np.random.default_rng(seed)
    scene = Scene.random(rng)
    side = {"left": 1.0, "right": -1.0}
    keys = {arm: random_keyframes(rng, side[arm], n_waypoints=config.n_waypoints) for arm in config.arms}
    duration = max(keyframes_end(k) for k in keys.values())
    n = int(np.floor(duration * config.fps)) + 1
    t_ns = uniform_timestamps_ns(n, config.fps)
    t_s = t_ns / NS_PER_S
    camera = FisheyeCamera(width=config.image_size, height=config.image_size, fov_deg=config.fov_deg)
    arms, cameras = {}, {}
    for arm in config.arms:
        pos, quat, grip = sample_keyframes(keys[arm], t_s)
        arms[arm] = ArmTrack(t_ns=t_ns, position=pos, quat_xyzw=quat, gripper_width=grip)
        cameras[f"{arm}_wrist"] = CameraStream(frames=RenderedFrames(scene, camera, pos, quat), t_ns=t_ns,
                                               intrinsics={"model": "equidistant", "fov_deg": config.fov_deg,
                                                           "width": config.image_size, "height": config.image_size})
    return Episode(
        episode_id=episode_id or f"synth-{seed}",
        source="synthetic",
        format="synthetic",
        arms=arms,
        cameras=cameras,
        task=TASKS[int(rng.integers(len(TASKS)))],
        metadata={"seed": seed, "fps": config.fps,
                  "objects": [{"label": o.label, "center_xy": o.center_xy, "half_xy": o.half_xy, "yaw": o.yaw}
                              for o in scene.objects]},
    )


def write_episodes(episodes: Sequence[Episode], writer: str, out_dir: Path, name: str, *, fps: float) -> Path:
    """Store ``episodes`` with ``writer`` under ``out_dir``; returns the container path.

    Single-episode writers take exactly one episode. Raises
    :class:`~vista_core.formats.base.NotRepresentable` when an episode cannot be stored as given.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if writer not in MULTI_EPISODE and len(episodes) != 1:
        raise ValueError(f"{writer} stores one episode per container")
    path = _write(episodes, writer, out_dir, name, fps)
    write_sidecar(path, episodes)  # the scene truth, for the ground-truth VQA annotator
    return path


def _write(episodes: Sequence[Episode], writer: str, out_dir: Path, name: str, fps: float) -> Path:
    ep = episodes[0]
    if writer == "fastumi_hdf5":
        return fastumi_hdf5.write(ep, out_dir / f"{name}.hdf5", fps=fps)
    if writer == "fastumi_session":
        return fastumi_session.write(ep, out_dir / f"session_{name}", fps=fps)
    if writer == "slam_csv":
        return slam_csv.write(ep, out_dir / name, fps=fps)
    if writer == "umi_zarr":
        return umi_zarr.write(episodes, out_dir / f"{name}.zarr.zip", fps=fps)
    if writer == "lerobot_v21":
        return lerobot.write_v21(episodes, out_dir / name, fps=int(round(fps)))
    if writer == "lerobot_v30":
        lerobot.write_v30(episodes, out_dir / name, fps=int(round(fps)))
        return out_dir / name
    if writer == "lerobot_umi":
        return lerobot.write_v21(episodes, out_dir / name, fps=int(round(fps)), convention="umi")
    if writer == "fastumi_hdf5_hands":
        return fastumi_hdf5.write_hands(ep, out_dir / f"{name}.hdf5", fps=fps)
    raise ValueError(f"unknown writer '{writer}'; known: {', '.join(WRITERS)}")


def inject(ep: Episode, fault: str, writer: str, seed: int = 0) -> Episode:
    """Apply an episode-level fault (a no-op for file-level ones, see :func:`damage`)."""
    spec = FAULTS[fault]
    if writer not in spec.writers:
        raise ValueError(f"fault '{fault}' cannot be represented in {writer} (supported: {', '.join(spec.writers)})")
    if spec.level != "episode":
        return ep
    ep.metadata["writer"] = writer
    return EPISODE_FAULTS[fault](ep, np.random.default_rng(seed))


def damage(path: Path, fault: str, seed: int = 0) -> None:
    """Apply a file-level fault to a written container."""
    if FAULTS[fault].level == "file":
        FILE_FAULTS[fault](Path(path), np.random.default_rng(seed))


def arms_for(writer: str, dual: bool) -> tuple[str, ...]:
    return ("right",) if writer == "slam_csv" or not dual else ("left", "right")


@dataclass
class MixedPlan:
    """Where each generated episode went and which codes the pre-check must report."""

    expected: dict[str, list[str]] = field(default_factory=dict)  # episode_id -> [] or [code]
    faults: dict[str, str] = field(default_factory=dict)  # episode_id -> fault name

    def to_json(self) -> str:
        return json.dumps({"expected": self.expected, "faults": self.faults}, indent=2, sort_keys=True)


# (writer, episodes); single-episode writers hold one episode per container
MIXED_LAYOUT = (("fastumi_hdf5", 6), ("fastumi_hdf5_hands", 2), ("fastumi_session", 6), ("slam_csv", 4), ("umi_zarr", 4),
                ("lerobot_v21", 2), ("lerobot_umi", 2), ("lerobot_v30", 4))
MIXED_FAULTS = (  # (writer, fault): ten distinct faults over single-episode and container formats
    ("fastumi_hdf5", "time_gap"), ("fastumi_hdf5", "non_finite"), ("fastumi_hdf5", "corrupt_file"),
    ("fastumi_session", "gripper_gap"), ("fastumi_session", "bad_quaternion"), ("fastumi_session", "arms_not_overlapping"),
    ("slam_csv", "tracking_jump"), ("slam_csv", "undecodable_video"),
    ("umi_zarr", "too_short"), ("lerobot_v21", "non_monotonic"),
)


def make_mixed_dataset(out: Path, *, seed: int = 0, config: SynthConfig = SynthConfig(image_size=48, n_waypoints=2),
                       layout=MIXED_LAYOUT, faults=MIXED_FAULTS) -> MixedPlan:
    """A folder of mixed-format episodes (30 by default, 10 faulty); returns the expected codes."""
    out = Path(out)
    plan = MixedPlan()
    todo = {w: [f for ww, f in faults if ww == w] for w, _ in layout}
    s = seed * 1000
    for writer, count in layout:
        pending = list(todo[writer])
        if writer in MULTI_EPISODE:
            name = {"umi_zarr": "umi_dataset", "lerobot_v21": "lerobot_v21_dataset", "lerobot_v30": "lerobot_v30_dataset",
                    "lerobot_umi": "lerobot_umi_dataset"}[writer]
            eps = []
            for k in range(count):
                ep = synth_episode(s := s + 1, SynthConfig(**{**config.__dict__, "arms": arms_for(writer, True)}))
                fault = pending.pop(0) if pending and k == count - 1 else None
                if fault:
                    ep = inject(ep, fault, writer, seed=s)
                eps.append((ep, fault))
            path = write_episodes([e for e, _ in eps], writer, out / writer, name, fps=config.fps)
            for k, (_, fault) in enumerate(eps):
                eid = f"{writer}/{path.name}#{k:04d}" if writer == "umi_zarr" else f"{writer}/{path.name}#{k:06d}"
                plan.expected[eid] = [FAULTS[fault].code] if fault else []
                if fault:
                    plan.faults[eid] = fault
            continue
        for k in range(count):
            ep = synth_episode(s := s + 1, SynthConfig(**{**config.__dict__, "arms": arms_for(writer, True)}))
            fault = pending.pop(0) if pending else None
            if fault:
                ep = inject(ep, fault, writer, seed=s)
            path = write_episodes([ep], writer, out / writer, f"episode_{k}", fps=config.fps)
            if fault:
                damage(path, fault, seed=s)
            eid = path.relative_to(out).as_posix()
            plan.expected[eid] = [FAULTS[fault].code] if fault else []
            if fault:
                plan.faults[eid] = fault
    (out / "expected_precheck.json").write_text(plan.to_json())
    return plan
