"""The robot-side safety clamp applied to every Cartesian target before it is queued.

For each arm, relative to the previous target (the last queued one, or the current pose):

* translation: a step longer than ``max_step_m`` is shortened to ``max_step_m`` along its direction;
* rotation: a step larger than ``max_step_rad`` is cut to ``max_step_rad`` along the same geodesic
  (slerp), quaternions ``xyzw``, unit length enforced;
* workspace: the position is clipped into the box ``[workspace_min, workspace_max]``;
* gripper: the width is clipped to ``[gripper_min_m, gripper_max_m]``.

:func:`clamp_target` returns the safe target and whether anything was changed.
"""

from __future__ import annotations

import numpy as np

from vista_core.deploy.config import SafetyConfig


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def _conj(q: np.ndarray) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def rotation_angle(q_from: np.ndarray, q_to: np.ndarray) -> float:
    """Geodesic angle (rad) between two unit quaternions ``xyzw``."""
    d = abs(float(np.dot(q_from, q_to)))
    return 2.0 * float(np.arccos(min(1.0, d)))


def slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    if np.dot(q0, q1) < 0:
        q1 = -q1
    rel = _quat_mul(_conj(q0), q1)
    angle = 2.0 * np.arctan2(np.linalg.norm(rel[:3]), rel[3])
    if angle < 1e-12:
        return q0.copy()
    axis = rel[:3] / np.linalg.norm(rel[:3])
    half = 0.5 * angle * t
    step = np.concatenate([axis * np.sin(half), [np.cos(half)]])
    out = _quat_mul(q0, step)
    return out / np.linalg.norm(out)


def clamp_target(poses: np.ndarray, gripper: np.ndarray, prev_poses: np.ndarray, limits: SafetyConfig) -> tuple[np.ndarray, np.ndarray, bool]:
    """(safe poses (A, 7), safe gripper (A,), clamped?) for a target after ``prev_poses`` (A, 7)."""
    out = np.array(poses, dtype=np.float64, copy=True)
    changed = False
    lo, hi = np.asarray(limits.workspace_min), np.asarray(limits.workspace_max)
    for a in range(out.shape[0]):
        q = out[a, 3:] / np.linalg.norm(out[a, 3:])
        step = out[a, :3] - prev_poses[a, :3]
        dist = float(np.linalg.norm(step))
        if dist > limits.max_step_m:
            out[a, :3] = prev_poses[a, :3] + step * (limits.max_step_m / dist)
            changed = True
        q_prev = prev_poses[a, 3:] / np.linalg.norm(prev_poses[a, 3:])
        ang = rotation_angle(q_prev, q)
        if ang > limits.max_step_rad:
            q = slerp(q_prev, q, limits.max_step_rad / ang)
            changed = True
        out[a, 3:] = q
        clipped = np.clip(out[a, :3], lo, hi)
        if not np.array_equal(clipped, out[a, :3]):
            out[a, :3] = clipped
            changed = True
    g = np.clip(np.asarray(gripper, dtype=np.float64), limits.gripper_min_m, limits.gripper_max_m)
    changed = changed or not np.array_equal(g, gripper)
    return out, g, changed
