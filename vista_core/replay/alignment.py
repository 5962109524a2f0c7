"""UMI trajectory -> robot frame, resampled to the control rate.

Placement (SPEC §5, per embodiment ``alignment``): each arm's demonstration is taken relative to
its first sample and applied at the arm's home TCP pose ``(p_h, R_h)``::

    p(t) = p_h + b + A (p_umi(t) - p_umi(0))
    R(t) = A R_umi(t) R_umi(0)^T A^T R_h

with ``A`` the UMI-tracking-frame -> robot-frame rotation (``axes_wxyz``) and ``b`` the base
offset. Data ``left`` drives the robot's ``left`` arm; single-arm data drives
``alignment.single_arm`` while the other arm holds home. Resampling is by timestamps onto a
uniform grid at ``control_hz`` over the time all driven arms share: positions and gripper linearly,
orientations by SLERP (shortest arc: q and -q are one rotation), from the usable samples only (a
tracker-lost sample, which SLAM writes as zeros, is bridged).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vista_core.embodiment import Embodiment
from vista_core.episode import NS_PER_S, ArmTrack, Episode
from vista_core.rotations import normalize, quat_conjugate, quat_multiply, quat_to_matrix, slerp, wxyz_to_xyzw, xyzw_to_wxyz


@dataclass
class ArmTargets:
    """Desired TCP pose per control tick: positions (T, 3) m, quaternions (T, 4) wxyz, gripper (T,) m."""

    position: np.ndarray
    quat_wxyz: np.ndarray
    gripper_m: np.ndarray | None


@dataclass(frozen=True)
class Placement:
    """A rigid placement of the whole demonstration on top of the home alignment: a yaw about the
    robot's vertical axis through the pivot (the mean of the driven arms' first TCP positions),
    then a translation, in the robot frame (m, degrees). Both arms move together, so their relative
    pose is the demonstration's. ``Placement()`` is the home placement (the paper's rule)."""

    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0

    @property
    def is_home(self) -> bool:
        return not any(self.offset_m) and not self.yaw_deg

    def apply(self, arms: dict[str, "ArmTargets"]) -> dict[str, "ArmTargets"]:
        if self.is_home:
            return arms
        pivot = np.mean([a.position[0] for a in arms.values()], axis=0)
        half = np.radians(self.yaw_deg) / 2.0
        qz = np.array([0.0, 0.0, np.sin(half), np.cos(half)])  # xyzw, about the robot's z
        Mz = quat_to_matrix(qz)
        off = np.asarray(self.offset_m, float)
        out = {}
        for name, a in arms.items():
            pos = pivot + (a.position - pivot) @ Mz.T + off
            quat = normalize(quat_multiply(qz, wxyz_to_xyzw(a.quat_wxyz)))
            out[name] = ArmTargets(position=pos, quat_wxyz=xyzw_to_wxyz(quat), gripper_m=a.gripper_m)
        return out


@dataclass
class AlignedTrajectory:
    t_s: np.ndarray  # (T,) seconds from the first tick
    control_hz: float
    arms: dict[str, ArmTargets]  # robot arm name -> targets
    source_arms: dict[str, str]  # robot arm -> data arm


def resample(t_ns: np.ndarray, values: np.ndarray, grid_ns: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` (N, k) at ``grid_ns``."""
    x = (t_ns - t_ns[0]).astype(np.float64)
    g = (grid_ns - t_ns[0]).astype(np.float64)
    return np.stack([np.interp(g, x, values[:, k]) for k in range(values.shape[1])], axis=1)


def resample_quat(t_ns: np.ndarray, q_xyzw: np.ndarray, grid_ns: np.ndarray) -> np.ndarray:
    """SLERP of unit quaternions (xyzw) at ``grid_ns``."""
    x = (t_ns - t_ns[0]).astype(np.float64)
    g = np.clip((grid_ns - t_ns[0]).astype(np.float64), x[0], x[-1])
    i = np.clip(np.searchsorted(x, g, side="right") - 1, 0, len(x) - 2)
    u = np.where(x[i + 1] > x[i], (g - x[i]) / np.maximum(x[i + 1] - x[i], 1e-12), 0.0)
    return slerp(q_xyzw[i], q_xyzw[i + 1], u)


def usable_track(arm: ArmTrack) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_ns, positions, unit quaternions xyzw) of the arm's usable samples (finite, tracked)."""
    ok = arm.usable()
    q = arm.quat_xyzw[: ok.shape[0]][ok]
    return arm.t_ns[: ok.shape[0]][ok], arm.position[: ok.shape[0]][ok], q / np.linalg.norm(q, axis=1, keepdims=True)


def usable_gripper(arm: ArmTrack, grid_ns: np.ndarray) -> np.ndarray | None:
    """Gripper width at ``grid_ns`` from its finite samples (None with fewer than two)."""
    if arm.gripper_width is None:
        return None
    k = min(arm.gripper_width.shape[0], arm.gripper_t_ns.shape[0])
    ok = np.isfinite(arm.gripper_width[:k])
    if ok.sum() < 2:
        return None
    return resample(arm.gripper_t_ns[:k][ok], arm.gripper_width[:k][ok][:, None], grid_ns)[:, 0]


def align(ep: Episode, emb: Embodiment, control_hz: float = 50.0, placement: Placement | None = None,
          time_scale: float = 1.0) -> AlignedTrajectory:
    """Desired robot TCP poses at ``control_hz`` for every arm the episode drives.

    ``placement`` moves the whole demonstration rigidly (:class:`Placement`); ``time_scale`` k >= 1
    plays it k times slower (the retimed demonstration: same path, every time stamp times k)."""
    if not time_scale > 0:
        raise ValueError(f"time_scale must be > 0, got {time_scale}")
    al = emb.spec.alignment
    if len(ep.arms) == 1:
        mapping = {al.single_arm: ep.arm_names[0]}
    else:
        mapping = {a: a for a in ep.arm_names if a in emb.arms}
    missing = [a for a in mapping if a not in emb.arms]
    if missing:
        raise ValueError(f"{emb.name} has no arm {missing}")
    tracks = {d: usable_track(ep.arms[d]) for d in mapping.values()}
    if any(t[0].size < 2 for t in tracks.values()):
        raise ValueError("an arm has fewer than two usable pose samples")
    start = max(int(t[0][0]) for t in tracks.values())
    end = min(int(t[0][-1]) for t in tracks.values())
    if end <= start:
        raise ValueError("the driven arms share no time span")
    step = NS_PER_S / control_hz / time_scale  # in the recording's time
    n = int(np.floor((end - start) / step)) + 1
    grid = start + np.round(np.arange(n) * step).astype(np.int64)
    qA = normalize(wxyz_to_xyzw(np.asarray(al.axes_wxyz, float)))  # data axes -> robot axes
    MA = quat_to_matrix(qA)
    base = np.asarray(al.base_offset_m, float)
    arms: dict[str, ArmTargets] = {}
    for robot_arm, data_arm in mapping.items():
        src = ep.arms[data_arm]
        t_ok, pos_ok, q = tracks[data_arm]
        pos = resample(t_ok, pos_ok, grid)
        quat = resample_quat(t_ok, q, grid)
        p_home, q_home_wxyz = emb.home_tcp(robot_arm)
        q_home = normalize(wxyz_to_xyzw(q_home_wxyz))
        quat = normalize(quat)
        rel = quat_multiply(quat, quat_conjugate(quat[0]))  # world-frame rotation since the first tick
        R = normalize(quat_multiply(quat_multiply(quat_multiply(qA, rel), quat_conjugate(qA)), q_home))
        p = p_home + base + (pos - pos[0]) @ MA.T
        grip = usable_gripper(src, grid)
        if grip is not None:
            if src.gripper_normalized and emb.arms[robot_arm].gripper is not None:
                grip = grip * emb.arms[robot_arm].gripper.max_width_m
        arms[robot_arm] = ArmTargets(position=p, quat_wxyz=xyzw_to_wxyz(R), gripper_m=grip)
    arms = (placement or Placement()).apply(arms)
    return AlignedTrajectory(t_s=np.arange(n) / control_hz, control_hz=control_hz, arms=arms, source_arms=mapping)


class DemoFrame:
    """The alignment of one arm as a map between a demonstration's recording frame and the robot's
    base frame, for a demonstration that starts at ``(p0, q0)`` (m, xyzw)::

        robot:  p_r = p_h + b + A (p - p0),      R_r = A R R0^T A^T R_h
        demo:   p   = A^T (p_r - p_h - b) + p0,  R   = A^T R_r R_h^T A R0

    (the formulas of :func:`align`), so a policy trained in the recording frame can be run on the
    robot from the same start: readings go through :meth:`to_demo`, its targets through :meth:`to_robot`.
    Arrays are (N, 3) / (N, 4) or single poses."""

    def __init__(self, emb: Embodiment, arm: str, p0: np.ndarray, q0_xyzw: np.ndarray):
        al = emb.spec.alignment
        self.qA = normalize(wxyz_to_xyzw(np.asarray(al.axes_wxyz, float)))
        self.MA = quat_to_matrix(self.qA)
        self.base = np.asarray(al.base_offset_m, float)
        p_h, q_h = emb.home_tcp(arm)
        self.p_h, self.q_h = np.asarray(p_h, float), normalize(wxyz_to_xyzw(q_h))
        self.p0, self.q0 = np.asarray(p0, float), normalize(np.asarray(q0_xyzw, float))

    def to_robot(self, p: np.ndarray, q_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rel = quat_multiply(normalize(np.asarray(q_xyzw, float)), quat_conjugate(self.q0))
        R = quat_multiply(quat_multiply(quat_multiply(self.qA, rel), quat_conjugate(self.qA)), self.q_h)
        return self.p_h + self.base + (np.asarray(p, float) - self.p0) @ self.MA.T, normalize(R)

    def to_demo(self, p_r: np.ndarray, q_r_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rel = quat_multiply(normalize(np.asarray(q_r_xyzw, float)), quat_conjugate(self.q_h))
        R = quat_multiply(quat_multiply(quat_multiply(quat_conjugate(self.qA), rel), self.qA), self.q0)
        return (np.asarray(p_r, float) - self.p_h - self.base) @ self.MA + self.p0, normalize(R)
