"""A policy in closed loop on a simulated robot, from the start of a held-out demonstration.

Each control tick k (period ``1 / fps`` s, the dataset's rate, so chunk step j is j ticks ahead):

1. every ``replan`` ticks the policy gets an observation -- the reached TCP of the driven arm and
   its gripper width, mapped into the demonstration's recording frame (:class:`DemoFrame`, the
   replay's own alignment: the held-out demonstration's first pose sits at the robot's home TCP),
   the wrist image rendered from the demonstration's scene at that pose, and the task -- and
   returns an action chunk, mapped back into the robot frame and added to an ACT temporal
   ensemble (what the deployment service runs);
2. the ensemble's target for the end of the tick is the policy's *desired* pose; the robot-side
   safety clamp (:func:`~vista_core.deploy.safety.clamp_target`) makes it safe, and the simulated
   robot (:class:`robots.sim_robot.MujocoSimRobot`: the replay's IK under joint limits and a
   per-tick velocity budget, position servos under MuJoCo dynamics) executes it for one tick;
3. the reached TCP is read back.

The other arm holds its home pose. Noise for the flow's start comes from ``seed`` per rollout and
call, so a rollout is reproducible and every policy sees the same noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from vista_core.deploy.config import SafetyConfig
from vista_core.deploy.ensemble import Chunk, TemporalEnsembler
from vista_core.deploy.safety import clamp_target
from vista_core.episode import NS_PER_S
from vista_core.replay.alignment import DemoFrame


@dataclass(frozen=True)
class RolloutStart:
    """Where a rollout begins: the held-out demonstration's first pose (recording frame, m and
    quaternion xyzw), its gripper width (m), its task, and its scene for the wrist images (None:
    the simulated robot's own)."""

    episode_id: str
    position: np.ndarray
    quat_xyzw: np.ndarray
    gripper_m: float
    task: str
    scene: Any = None
    camera: Any = None


@dataclass
class Rollout:
    """Per tick (T,): desired and reached TCP poses (robot frame, xyz m + quaternion xyzw), the
    desired gripper (m), whether the safety clamp changed the target and whether the IK missed."""

    episode_id: str
    fps: float
    desired: np.ndarray
    reached: np.ndarray
    gripper: np.ndarray
    clamped: np.ndarray
    ik_failed: np.ndarray
    frame: DemoFrame

    def desired_in_demo_frame(self) -> tuple[np.ndarray, np.ndarray]:
        return self.frame.to_demo(self.desired[:, :3], self.desired[:, 3:])


def run_rollout(policy: Any, robot: Any, start: RolloutStart, *, fps: float, ticks: int, replan: int = 3,
                seed: int = 0, safety: SafetyConfig | None = None) -> Rollout:
    """One closed-loop rollout of ``ticks`` ticks (see the module doc) on a fresh ``robot`` at home
    (:class:`robots.sim_robot.MujocoSimRobot` at ``fps``: ``emb``, ``arms``, ``read``, ``step``,
    ``ik_failures``); ``policy`` has ``infer(observations[, noise])`` and ``horizon``
    (:class:`~vista_core.learn.policy.VistaPolicy`)."""
    emb = robot.emb
    arm = emb.spec.alignment.single_arm
    i_arm = robot.arms.index(arm)
    frame = DemoFrame(emb, arm, start.position, start.quat_xyzw)
    limits = safety or SafetyConfig()
    ens = TemporalEnsembler("act")
    dt_ns = NS_PER_S / fps
    rng = np.random.default_rng([seed, 0x2011])
    reading = robot.read(with_images=False)
    prev = reading.poses.copy()
    hold_pose, hold_grip = reading.poses.copy(), reading.gripper.copy()
    grip_now = float(start.gripper_m)
    desired, reached, grips, clamped, failed = [], [], [], [], []
    dim = int(policy.model.cfg.action_dim) if hasattr(policy, "model") else None
    for k in range(ticks):
        if k % replan == 0:
            pose = reading.poses[i_arm]
            p_d, q_d = frame.to_demo(pose[:3], pose[3:])
            if start.scene is not None:
                image = start.camera.render(start.scene, p_d, q_d)
            else:
                image = robot.read(with_images=True).images[f"{arm}_wrist"]
            obs = {"images": [image], "state": np.concatenate([p_d, q_d, [grip_now]]), "task": start.task}
            noise = (torch.from_numpy(rng.standard_normal((1, policy.horizon, dim)).astype(np.float32)) if dim else None)
            chunk = policy.infer([obs], noise=noise)[0] if dim else policy.infer([obs])[0]
            p_r, q_r = frame.to_robot(chunk[:, :3], chunk[:, 3:7])
            ens.add(Chunk(int(round(k * dt_ns)), 1.0 / fps, np.concatenate([p_r, q_r], axis=1)[:, None, :],
                          chunk[:, 7:8].astype(np.float64)))
        tgt = ens.target_at(int(round((k + 1) * dt_ns)))
        poses, grip = hold_pose.copy(), hold_grip.copy()
        if tgt is not None:
            poses[i_arm], grip[i_arm] = tgt.poses[0], tgt.gripper[0]
        safe, safe_grip, was_clamped = clamp_target(poses, grip, prev, limits)
        before = robot.ik_failures
        robot.step(safe, safe_grip)
        reading = robot.read(with_images=False)
        grip_now = float(reading.gripper[i_arm])
        desired.append(poses[i_arm])
        reached.append(reading.poses[i_arm].copy())
        grips.append(grip[i_arm])
        clamped.append(was_clamped)
        failed.append(robot.ik_failures > before)
        prev = safe
    return Rollout(start.episode_id, fps, np.array(desired), np.array(reached), np.array(grips), np.array(clamped),
                   np.array(failed), frame)


def desired_as_episode(r: Rollout, start: RolloutStart):
    """The desired trajectory as a demonstration in the recording frame: the start pose at t = 0,
    then the desired pose of tick k at t = (k + 1) / fps (so the replay's alignment puts it where
    the policy asked)."""
    from vista_core.episode import ArmTrack, Episode, uniform_timestamps_ns

    p, q = r.desired_in_demo_frame()
    pos = np.vstack([start.position[None], p])
    quat = np.vstack([start.quat_xyzw[None], q])
    grip = np.concatenate([[start.gripper_m], r.gripper])
    t_ns = uniform_timestamps_ns(len(pos), r.fps)
    return Episode(f"{r.episode_id}-desired", "rollout", "rollout",
                   {"right": ArmTrack(t_ns=t_ns, position=pos, quat_xyzw=quat, gripper_width=np.clip(grip, 0.0, None))})
