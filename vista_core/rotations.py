"""Quaternion and rotation helpers.

Convention used everywhere in ``vista_core``: quaternions are **scalar-last** ``[x, y, z, w]``
(the order of TUM files, FastUMI, LeRobot's UMI convention and ``scipy.spatial.transform``).
MuJoCo uses scalar-first ``[w, x, y, z]``; convert at that boundary with :func:`xyzw_to_wxyz`.
Rotation vectors (axis-angle) are ``axis * angle`` with the angle in radians.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def quat_norm(q_xyzw: ArrayLike) -> FloatArray:
    """Euclidean norm of each quaternion, shape ``(...,)``."""
    return np.linalg.norm(np.asarray(q_xyzw, dtype=np.float64), axis=-1)


def normalize(q_xyzw: ArrayLike) -> FloatArray:
    """Unit quaternions with a non-negative scalar part (canonical hemisphere)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0) or not np.all(np.isfinite(n)):
        raise ValueError("cannot normalize a zero or non-finite quaternion")
    q = q / n
    return np.where(q[..., 3:4] < 0, -q, q)


def continuous_hemisphere(q_xyzw: ArrayLike) -> FloatArray:
    """A quaternion sequence with each sign chosen so consecutive ones have a non-negative dot
    product (q and -q are one rotation; this removes sign jumps, not rotation)."""
    q = np.array(q_xyzw, dtype=np.float64, copy=True)
    if q.shape[0] < 2:
        return q
    flip = np.sum(q[1:] * q[:-1], axis=-1) < 0
    sign = np.concatenate([[1.0], np.cumprod(np.where(flip, -1.0, 1.0))])
    return q * sign[:, None]


def xyzw_to_wxyz(q: ArrayLike) -> FloatArray:
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def wxyz_to_xyzw(q: ArrayLike) -> FloatArray:
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def rotvec_to_quat(rotvec: ArrayLike) -> FloatArray:
    """Rotation vectors ``(..., 3)`` (rad) -> unit quaternions ``(..., 4)`` xyzw, w >= 0."""
    r = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a, with its limit 1/2 at a -> 0
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 1e-12, angle, 1.0), 0.5 - angle**2 / 48.0)
    q = np.concatenate([r * k, np.cos(half)], axis=-1)
    return np.where(q[..., 3:4] < 0, -q, q)


def quat_to_rotvec(q_xyzw: ArrayLike) -> FloatArray:
    """Unit quaternions ``(..., 4)`` xyzw -> rotation vectors ``(..., 3)`` with angle in [0, pi]."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    q = np.where(q[..., 3:4] < 0, -q, q)
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., 3:4])
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0 / np.maximum(q[..., 3:4], 1e-300))
    return v * k


def quat_multiply(a_xyzw: ArrayLike, b_xyzw: ArrayLike) -> FloatArray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    a = np.asarray(a_xyzw, dtype=np.float64)
    b = np.asarray(b_xyzw, dtype=np.float64)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_conjugate(q_xyzw: ArrayLike) -> FloatArray:
    q = np.asarray(q_xyzw, dtype=np.float64)
    return np.concatenate([-q[..., :3], q[..., 3:4]], axis=-1)


def quat_angle_between(a_xyzw: ArrayLike, b_xyzw: ArrayLike) -> FloatArray:
    """Geodesic angle (rad, in [0, pi]) between unit quaternions ``a`` and ``b``.

    ``theta = 2 * atan2(|v|, |w|)`` of the relative rotation ``conj(a) * b``; sign-invariant
    (q and -q are the same rotation) and accurate for small angles.
    """
    rel = quat_multiply(quat_conjugate(a_xyzw), b_xyzw)
    return 2.0 * np.arctan2(np.linalg.norm(rel[..., :3], axis=-1), np.abs(rel[..., 3]))


def quat_to_matrix(q_xyzw: ArrayLike) -> FloatArray:
    """Unit quaternions ``(..., 4)`` xyzw -> rotation matrices ``(..., 3, 3)``."""
    q = normalize(q_xyzw)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def slerp(a_xyzw: ArrayLike, b_xyzw: ArrayLike, u: ArrayLike) -> FloatArray:
    """Spherical linear interpolation from ``a`` (u = 0) to ``b`` (u = 1), shortest arc.

    ``a``/``b`` broadcast against ``u[..., None]``. Falls back to normalized lerp when the two
    rotations are closer than 1e-6 rad.
    """
    a = normalize(a_xyzw)
    b = normalize(b_xyzw)
    u = np.asarray(u, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    small = theta < 1e-6
    sin_t = np.where(small, 1.0, np.sin(theta))
    wa = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / sin_t)
    wb = np.where(small, u, np.sin(u * theta) / sin_t)
    out = wa * a + wb * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)
