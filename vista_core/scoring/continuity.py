"""Trajectory continuity s_tc (embodiment-agnostic), from consecutive raw samples.

Per consecutive pair t: positional step ``d_p`` (mm) and angular step ``d_r`` (deg); the step's
score is ``min(g_pos(d_p), g_rot(d_r))`` and s_tc is the minimum over all pairs and arms. Because
g is non-increasing, that equals ``min(g_pos(max d_p), g_rot(max d_r))``: the raw maxima are stored
and any later change of g needs no recomputation from samples. Only usable samples count
(:meth:`~vista_core.episode.ArmTrack.usable`: a tracker-lost sample is bridged, as the pre-check
allows). The thresholds are per sample, so
s_tc depends on the sample rate; the rate used (median over arms) is reported with the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vista_core.episode import NS_PER_S, Episode
from vista_core.rotations import quat_angle_between
from vista_core.scoring.curves import GCurve, rotation_curve, translation_curve
from vista_core.stats import median


@dataclass(frozen=True)
class ContinuityMeasures:
    """Raw maxima over consecutive samples: largest step in metres and degrees, and where."""

    max_step_pos_m: float
    max_step_rot_deg: float
    pos_arm: str | None
    pos_index: int  # the step ends at this sample index (-1: no step)
    pos_t_s: float
    rot_arm: str | None
    rot_index: int
    rot_t_s: float
    sample_hz: float
    n_steps: int


def continuity_measures(ep: Episode) -> ContinuityMeasures:
    """Largest per-sample translation and rotation over every arm's raw samples."""
    best_p = (0.0, None, -1, 0.0)
    best_r = (0.0, None, -1, 0.0)
    rates, n_steps = [], 0
    for name in ep.arm_names:
        arm = ep.arms[name]
        idx = np.flatnonzero(arm.usable())  # across a bridged tracking loss: one step
        if idx.size < 2:
            continue
        t = arm.t_ns[idx]
        q = arm.quat_xyzw[idx] / np.linalg.norm(arm.quat_xyzw[idx], axis=1, keepdims=True)
        dp = np.linalg.norm(np.diff(arm.position[idx], axis=0), axis=1)
        dr = np.degrees(quat_angle_between(q[:-1], q[1:]))  # sign-invariant: q and -q are one rotation
        n_steps += dp.size
        rates.append(NS_PER_S / median(np.diff(t)))
        i, j = int(np.argmax(dp)), int(np.argmax(dr))
        if dp[i] > best_p[0] or best_p[1] is None:
            best_p = (float(dp[i]), name, int(idx[i + 1]), float(t[i + 1] - arm.t_ns[0]) / NS_PER_S)
        if dr[j] > best_r[0] or best_r[1] is None:
            best_r = (float(dr[j]), name, int(idx[j + 1]), float(t[j + 1] - arm.t_ns[0]) / NS_PER_S)
    return ContinuityMeasures(best_p[0], best_r[0], best_p[1], best_p[2], best_p[3], best_r[1], best_r[2], best_r[3],
                              median(rates) if rates else 0.0, n_steps)


def continuity_score(max_step_pos_m: float, max_step_rot_deg: float,
                     pos_curve: GCurve | None = None, rot_curve: GCurve | None = None) -> float:
    """s_tc from the raw maxima (position converted to mm for the translation curve)."""
    gp = (pos_curve or translation_curve())(1000.0 * max_step_pos_m)
    gr = (rot_curve or rotation_curve())(max_step_rot_deg)
    return float(min(gp, gr))
