"""MuJoCo simulated robots for the deployment service, one per embodiment in ``robots/``.

:class:`MujocoSimRobot` implements :class:`vista_core.deploy.robot_node.CartesianRobot`: a
Cartesian target per arm (TCP xyz + quaternion xyzw in the robot's base frame, gripper width in
metres) goes through the replay's mink IK (joint limits and a per-tick velocity budget) to joint
targets, which the position servos track under MuJoCo dynamics for one control tick
(:class:`~vista_core.replay.sim.JointServoSim`). Gripper fingers are set to the commanded width.

Wrist images come from the synthetic fisheye scene renderer (:mod:`vista_core.synth.scene`), with
the camera at each arm's TCP over a table plane ``table_below_home_m`` under the home TCPs —
cheap enough for several robots on one CPU; an offscreen MuJoCo render can replace it.
"""

from __future__ import annotations

import numpy as np

import robots
from vista_core.deploy.robot_node import RobotReading
from vista_core.replay.ik import IKParams, TickIK
from vista_core.replay.sim import JointServoSim
from vista_core.rotations import wxyz_to_xyzw, xyzw_to_wxyz
from vista_core.synth.scene import FisheyeCamera, Scene


class MujocoSimRobot:
    def __init__(self, embodiment: str, control_hz: float = 20.0, image_size: int = 64, seed: int = 0,
                 physics_hz: float = 500.0, table_below_home_m: float = 0.3):
        self.emb = robots.load(embodiment)
        self.arms = sorted(self.emb.arms)  # "left", "right"
        self.ik = TickIK(self.emb, self.arms, 1.0 / control_hz, IKParams(max_iters=4, collision_avoidance=False))
        self.sim = JointServoSim(self.emb, control_hz, physics_hz)
        self.q = self.emb.home_qpos.copy()
        self.camera = FisheyeCamera(width=image_size, height=image_size)
        self.scene = Scene.random(np.random.default_rng(seed))
        homes = np.array([self.emb.home_tcp(a)[0] for a in self.arms])
        self.table = np.array([homes[:, 0].mean(), homes[:, 1].mean(), homes[:, 2].min() - table_below_home_m])
        self.gripper = np.array([0.5 * (self.emb.arms[a].gripper.max_width_m if self.emb.arms[a].gripper else 0.0) for a in self.arms])
        self.ik_failures = 0

    def read(self, with_images: bool = True) -> RobotReading:
        poses = []
        for a in self.arms:
            p, q_wxyz = self.emb.site_pose(self.sim.data, self.emb.arms[a].ee_site_id)
            poses.append(np.concatenate([p, wxyz_to_xyzw(q_wxyz)]))
        poses_arr = np.array(poses)
        images = {}
        if with_images:
            for a, pose in zip(self.arms, poses_arr):
                images[f"{a}_wrist"] = self.camera.render(self.scene, pose[:3] - self.table, pose[3:])
        return RobotReading(poses_arr, self.gripper.copy(), images)

    def step(self, poses: np.ndarray, gripper: np.ndarray) -> None:
        targets = {a: (np.asarray(poses[i, :3]), xyzw_to_wxyz(np.asarray(poses[i, 3:]))) for i, a in enumerate(self.arms)}
        res = self.ik.solve(targets, self.q)
        self.ik_failures += int(not res.converged)
        q = res.q.copy()
        for i, a in enumerate(self.arms):
            arm = self.emb.arms[a]
            if arm.gripper is not None and arm.gripper_qpos_adr.size:
                q[arm.gripper_qpos_adr] = self.emb.gripper_qpos(a, float(gripper[i]))
                self.gripper[i] = float(np.clip(gripper[i], 0.0, arm.gripper.max_width_m))
        self.sim.step_tick(q)
        self.q = q
