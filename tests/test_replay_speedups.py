"""The replay's speed-ups change nothing: skipped distance queries are provably beyond reach, and
the frame-task residual over the QP's dofs is mink's."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

import robots
from vista_core.replay.collisions import PairDistances
from vista_core.replay.ik import TickIK, _FrameTask


@pytest.mark.parametrize("name", ["rm75", "acone", "r1pro"])
def test_pair_distances_equal_querying_every_pair(name):
    emb = robots.load(name)
    m = emb.model
    d = mujoco.MjData(m)
    pairs = np.asarray(emb.collision_pairs, int)
    reach = 0.1
    fast = PairDistances(m, pairs, reach)
    rng = np.random.default_rng(0)
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    q = emb.home_qpos.copy()
    fromto = np.zeros(6)
    hits = 0
    for k in range(150):
        # small steps, with a jump to a random posture every 50 calls
        q = rng.uniform(lo, hi) if k % 50 == 49 else np.clip(q + rng.normal(0, 0.03, m.nq), lo, hi)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        idx, dist = fast.query(d)
        brute = {i: mujoco.mj_geomDistance(m, d, int(a), int(b), reach + 0.2, fromto) for i, (a, b) in enumerate(pairs)}
        want = {i: v for i, v in brute.items() if v < reach}
        assert dict(zip(idx.tolist(), dist.tolist())) == pytest.approx(want, abs=1e-12)
        hits += len(want)
    assert hits > 0  # the motion does bring pairs within reach
    assert fast.resolved < 0.6 * 150 * len(pairs)  # and most queries were skipped


@pytest.mark.parametrize("name", ["rm75", "r1pro"])
def test_frame_residual_is_minks(name):
    emb = robots.load(name)
    ik = TickIK(emb, list(emb.arms), 0.02)
    cfg = ik.config
    rng = np.random.default_rng(1)
    cfg.update(np.clip(emb.home_qpos + rng.normal(0, 0.2, emb.model.nq), emb.model.jnt_range[:, 0], emb.model.jnt_range[:, 1]))
    for arm, task in ik.tasks.items():
        pos = rng.normal([0.4, 0.0, 0.5], 0.1)
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        task.set_target(pos, quat)
        ref = mink.FrameTask(emb.spec.arms[arm].ee_site, "site", position_cost=1.0, orientation_cost=0.3)
        ref.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat), pos))
        ref_cfg = mink.Configuration(emb.model, cfg.q.copy())
        wj, we, mu = ref.compute_qp_residual(ref_cfg)
        J, e = task.residual(cfg, ik.dofs)
        assert mu == 0.0
        np.testing.assert_allclose(J, wj[:, ik.dofs], atol=1e-12)
        np.testing.assert_allclose(e, we, atol=1e-12)
        np.testing.assert_allclose(task.error(cfg), ref.compute_error(ref_cfg), atol=1e-12)
        assert isinstance(task, _FrameTask)
