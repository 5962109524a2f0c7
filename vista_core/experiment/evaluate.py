"""A trained policy's closed-loop rollouts from held-out starts, each measured
(:mod:`vista_core.experiment.measures`) and its desired trajectory replayed as a demonstration."""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from vista_core.episode import Episode
from vista_core.experiment.measures import rollout_measures
from vista_core.experiment.rollout import RolloutStart, desired_as_episode, run_rollout
from vista_core.experiment.subsets import ExperimentInputError


def rollout_start(ep: Episode, truth: dict[str, Any] | None) -> RolloutStart:
    """The start of a held-out single-arm demonstration; its scene (the synthetic ground truth) when known."""
    if len(ep.arms) != 1:
        raise ExperimentInputError(f"{ep.episode_id}: the experiment runs single-arm demonstrations, this one has "
                                   f"{len(ep.arms)} arms")
    arm = ep.arms[ep.arm_names[0]]
    scene = camera = None
    if truth:
        from vista_core.synth.truth import frame_truth_from_json

        ft = frame_truth_from_json({"objects": truth["objects"], "camera": truth["camera"],
                                    "position": arm.position[0], "quat_xyzw": arm.quat_xyzw[0]})
        scene, camera = ft.scene, ft.camera
    grip = float(arm.gripper_width[0]) if arm.gripper_width is not None else 0.0
    return RolloutStart(ep.episode_id, np.asarray(arm.position[0], float), np.asarray(arm.quat_xyzw[0], float), grip,
                        ep.task or "", scene, camera)


def evaluate_policy(policy: Any, make_robot: Callable[[int], Any], starts: Sequence[RolloutStart], *, fps: float, ticks: int,
                    replan: int = 3, seed: int = 0, on_rollout: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """One rollout per start, each on a fresh robot ``make_robot(seed_i)`` at home (rollout i seeded
    by (seed, i): every policy gets the same noise), with its measures, the replay scores of its
    desired trajectory (default replay settings) and the start's episode id."""
    from vista_core.replay.engine import ReplayParams, score_episode

    out = []
    for i, st in enumerate(starts):
        robot = make_robot(seed * 10_007 + i)
        r = run_rollout(policy, robot, st, fps=fps, ticks=ticks, replan=replan, seed=seed * 10_007 + i)
        sc = score_episode(desired_as_episode(r, st), robot.emb, ReplayParams())
        m = rollout_measures(r.desired, r.reached, ik_failures=int(r.ik_failed.sum()), clamps=int(r.clamped.sum()),
                             s_ef=float(sc.s_ef), S=float(sc.S))
        out.append({"episode_id": st.episode_id, **m})
        if on_rollout:
            on_rollout(i)
    return out
