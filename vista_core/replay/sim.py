"""Joint-level execution: position servos with velocity feed-forward, stepped with MuJoCo dynamics.

Within a control tick of ``n = physics_hz / control_hz`` physics steps (default 500 Hz / 50 Hz),
the joint target moves linearly from the previous IK solution to the new one, and each actuator
receives ``ctrl = q* + (kv / kp) dq*/dt`` -- with MuJoCo's position actuator
``tau = kp (ctrl - q) - kv qdot`` this is the PD law ``kp (q* - q) + kv (dq* - qdot)``, clipped to
the actuator's force limit; gravity is compensated by the controller (``gravcomp``, counted against
the force limit). Contacts are off: self-collision is measured by distance, not resolved.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from vista_core.embodiment import Embodiment


class JointServoSim:
    def __init__(self, emb: Embodiment, control_hz: float, physics_hz: float = 500.0):
        m = copy.copy(emb.model)  # own copy: the timestep and contact flag below are the replay's
        self.emb, self.model = emb, m
        self.substeps = max(1, int(round(physics_hz / control_hz)))
        m.opt.timestep = 1.0 / (control_hz * self.substeps)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self.data = mujoco.MjData(m)
        self.data.qpos[:] = emb.home_qpos
        mujoco.mj_forward(m, self.data)
        self.act_qpos = np.array([m.jnt_qposadr[m.actuator_trnid[i, 0]] for i in range(m.nu)])
        kp = m.actuator_gainprm[:, 0]
        self.ff = np.where(kp > 0, -m.actuator_biasprm[:, 2] / np.where(kp > 0, kp, 1.0), 0.0)  # kv / kp
        self.q_target = emb.home_qpos.copy()
        self.tick_s = 1.0 / control_hz
        self._frac = np.arange(1, self.substeps + 1) / self.substeps

    def reset(self, q: np.ndarray) -> None:
        """Start at rest at ``q`` (full qpos vector), holding it."""
        self.data.qpos[:] = q
        self.data.qvel[:] = 0.0
        self.q_target = np.asarray(q, float).copy()
        mujoco.mj_forward(self.model, self.data)

    def step_tick(self, q_new: np.ndarray) -> None:
        """Run one control tick towards joint targets ``q_new`` (full qpos vector)."""
        m, d = self.model, self.data
        q_old = self.q_target
        dq = (q_new - q_old)[self.act_qpos]
        # every substep's control at once: q* moves linearly within the tick, plus velocity feed-forward
        ctrl = q_old[self.act_qpos] + self._frac[:, None] * dq + self.ff * (dq / self.tick_s)
        for row in ctrl:
            d.ctrl[:] = row
            mujoco.mj_step(m, d)
        self.q_target = q_new.copy()
        mujoco.mj_kinematics(m, d)  # site poses of the state reached at the tick's end
