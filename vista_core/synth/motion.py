"""Handheld-like end-effector motions: minimum-jerk segments between table-top waypoints.

World frame: the tracking frame, z up, the table surface at z = 0, x away from the operator.
The TCP frame's +z is the approach direction (the wrist camera looks along it); at the start
it points down at the table. Speeds follow human reaching: segment peak speeds 0.05-0.6 m/s
(a minimum-jerk segment peaks at 1.875x its mean speed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vista_core.rotations import normalize, slerp

GRIPPER_OPEN_M = 0.085
GRIPPER_CLOSED_M = 0.02
#: TCP pointing straight down (rotation of pi about world x), xyzw
DOWN_XYZW = np.array([1.0, 0.0, 0.0, 0.0])


def min_jerk(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Minimum-jerk profile s(u) = 10u^3 - 15u^4 + 6u^5 on u in [0, 1] (clipped)."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


@dataclass(frozen=True)
class Keyframe:
    """A waypoint reached at time ``t`` (s) and held for ``dwell`` s."""

    t: float
    dwell: float
    position: NDArray[np.float64]
    quat_xyzw: NDArray[np.float64]
    gripper: float


def random_keyframes(rng: np.random.Generator, side: float, *, n_waypoints: int, peak_speed: tuple[float, float] = (0.05, 0.6)) -> list[Keyframe]:
    """Waypoints for one hand; ``side`` +1 = left half of the table (y > 0), -1 = right."""
    start = np.array([0.45, side * 0.2, 0.25])
    pos = [start]
    for _ in range(n_waypoints):
        pos.append(np.array([rng.uniform(0.32, 0.62), side * rng.uniform(0.05, 0.35), rng.uniform(0.08, 0.32)]))
    quats = [DOWN_XYZW]
    for _ in range(n_waypoints):
        yaw = rng.uniform(-50, 50)
        tilt = rng.uniform(-15, 15, size=2)
        r = Rotation.from_euler("z", yaw, degrees=True) * Rotation.from_euler("xy", tilt, degrees=True) * Rotation.from_quat(DOWN_XYZW)
        quats.append(normalize(r.as_quat()))
    closed = False
    toggles = rng.random(n_waypoints) < 0.5
    toggles[int(rng.integers(n_waypoints))] = True  # every hand grasps at least once
    keys = [Keyframe(0.0, rng.uniform(0.2, 0.5), pos[0], quats[0], GRIPPER_OPEN_M)]
    t = keys[0].dwell
    for i in range(1, len(pos)):
        dist = float(np.linalg.norm(pos[i] - pos[i - 1]))
        peak = rng.uniform(*peak_speed)
        duration = max(dist * 1.875 / peak, 0.5)
        t += duration
        if toggles[i - 1]:
            closed = not closed
        dwell = rng.uniform(0.2, 0.6) if i < len(pos) - 1 else rng.uniform(0.5, 0.8)  # a last grasp completes
        keys.append(Keyframe(t, dwell, pos[i], quats[i], GRIPPER_CLOSED_M if closed else GRIPPER_OPEN_M))
        t += keys[-1].dwell
    return keys


def sample_keyframes(keys: list[Keyframe], t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Evaluate positions (m), quaternions (xyzw) and gripper width (m) at times ``t`` (s).

    Between the end of one keyframe's dwell and the next keyframe, pose follows a minimum-jerk
    profile (SLERP for rotation); the gripper moves during the first 0.4 s of the dwell.
    """
    pos = np.repeat(keys[-1].position[None], t.size, 0).astype(np.float64)
    quat = np.repeat(keys[-1].quat_xyzw[None], t.size, 0).astype(np.float64)
    grip = np.full(t.size, keys[-1].gripper, dtype=np.float64)
    for a, b in zip(keys[:-1], keys[1:]):
        t0 = a.t + a.dwell
        hold = (t >= a.t) & (t < t0)
        pos[hold], quat[hold] = a.position, a.quat_xyzw
        move = (t >= t0) & (t < b.t)
        s = min_jerk((t[move] - t0) / (b.t - t0))
        pos[move] = a.position + s[:, None] * (b.position - a.position)
        quat[move] = slerp(a.quat_xyzw, b.quat_xyzw, s)
        grip[(t >= a.t) & (t < b.t)] = a.gripper
    for prev, k in zip([keys[0]] + keys[:-1], keys):
        window = (t >= k.t) & (t < k.t + 0.4)
        s = min_jerk((t[window] - k.t) / 0.4)
        grip[window] = prev.gripper + s * (k.gripper - prev.gripper)
    first = t < keys[0].t
    pos[first], quat[first], grip[first] = keys[0].position, keys[0].quat_xyzw, keys[0].gripper
    return pos, quat, grip


def keyframes_end(keys: list[Keyframe]) -> float:
    return keys[-1].t + keys[-1].dwell
