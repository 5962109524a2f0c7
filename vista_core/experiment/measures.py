"""Per-rollout measures and their summaries.

Per tick k of a rollout (robot base frame): the position error ``|p_des,k - p_reached,k|`` (mm)
and the rotation error, the geodesic angle ``2 acos |<q_des,k, q_reached,k>|`` (deg), where
``des`` is the policy's target for tick k (before the safety clamp) and ``reached`` the TCP after
the tick. A tick is *within* when both are <= 5 mm and <= 1 deg (s_ef's perfect band). Task progress
of tick k is ``k / (T - 1)``; curves are the errors averaged into ``bins`` equal progress bins.

Summaries. The unit of replication is the training run: every subset is trained K times
(replicates; replicate r of each subset starts from the same initial weights, and the random
subsets are drawn afresh in each, :mod:`vista_core.experiment.subsets`). With K >= 2 a subset's
measure is the mean of its K replicate means (each the mean over that policy's rollouts from the
held-out starts), with the 95 % Student-t interval over the K replicate means (clipped to the
range the measure can take, ``RANGES``); a difference of two subsets is the paired difference
d_r = m_r(a) - m_r(b) (paired by initial weights), its mean and its 95 % t interval (K - 1
degrees of freedom). With K = 1 there is one policy per subset and the
intervals can only resample its rollouts (percentile bootstrap, ``n_boot`` resamples, seeded): they
hold the spread between starts, not between training runs, and the verdict says so.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from vista_core.rotations import quat_angle_between

WITHIN_MM, WITHIN_DEG = 5.0, 1.0
#: the measures every rollout has (the report's table rows, in order)
MEASURES = ("pos_err_mm", "rot_err_deg", "pos_err_max_mm", "within_share", "s_ef", "S", "ik_failures", "clamps")
TITLES = {"pos_err_mm": "mean position error (mm)", "rot_err_deg": "mean rotation error (deg)",
          "pos_err_max_mm": "largest position error (mm)", "within_share": "ticks within 5 mm / 1 deg (share)",
          "s_ef": "s_ef of the desired trajectory", "S": "S of the desired trajectory",
          "ik_failures": "IK failures (ticks)", "clamps": "safety clamps (ticks)"}
#: the range each measure's mean can take (None: unbounded); a subset's interval is clipped to it
RANGES: dict[str, tuple[float | None, float | None]] = {
    "pos_err_mm": (0.0, None), "rot_err_deg": (0.0, 180.0), "pos_err_max_mm": (0.0, None), "within_share": (0.0, 1.0),
    "s_ef": (0.0, 100.0), "S": (0.0, 100.0), "ik_failures": (0.0, None), "clamps": (0.0, None)}


def tick_errors(desired: np.ndarray, reached: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position error mm (T,), rotation error deg (T,)) of poses (T, 7): xyz m + quaternion xyzw
    (the geodesic angle, :func:`vista_core.rotations.quat_angle_between`)."""
    pos = 1000.0 * np.linalg.norm(desired[:, :3] - reached[:, :3], axis=1)
    return pos, np.degrees(quat_angle_between(desired[:, 3:], reached[:, 3:]))


def progress_curve(values: np.ndarray, bins: int = 20) -> list[float]:
    """``values`` (T,) averaged into ``bins`` equal bins of task progress k / (T - 1)."""
    v = np.asarray(values, float)
    if v.size == 0:
        return [float("nan")] * bins
    prog = np.arange(v.size) / max(v.size - 1, 1)
    idx = np.minimum((prog * bins).astype(int), bins - 1)
    return [float(v[idx == b].mean()) if np.any(idx == b) else float("nan") for b in range(bins)]


def rollout_measures(desired: np.ndarray, reached: np.ndarray, *, ik_failures: int, clamps: int, s_ef: float | None,
                     S: float | None, bins: int = 20) -> dict[str, Any]:
    pos, rot = tick_errors(desired, reached)
    within = (pos <= WITHIN_MM) & (rot <= WITHIN_DEG)
    return {"pos_err_mm": float(pos.mean()), "rot_err_deg": float(rot.mean()), "pos_err_max_mm": float(pos.max()),
            "within_share": float(within.mean()), "s_ef": s_ef, "S": S, "ik_failures": int(ik_failures), "clamps": int(clamps),
            "ticks": int(pos.size), "pos_curve_mm": progress_curve(pos, bins), "rot_curve_deg": progress_curve(rot, bins)}


def bootstrap_mean(values: Sequence[float], *, n_boot: int = 2000, seed: int = 0) -> dict[str, float]:
    """{"mean", "lo", "hi", "n"}: the mean and its 95 % percentile-bootstrap interval."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if v.size == 0:
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": 0}
    rng = np.random.default_rng([seed, 0xB007])
    means = v[rng.integers(0, v.size, (n_boot, v.size))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return {"mean": float(v.mean()), "lo": float(lo), "hi": float(hi), "n": int(v.size)}


def difference(a: Sequence[float], b: Sequence[float], *, n_boot: int = 2000, seed: int = 0) -> dict[str, Any]:
    """mean(a) - mean(b) over two policies' rollouts, its 95 % two-sample bootstrap interval (each
    policy's rollouts resampled on their own: the spread between starts counts, as it would on
    new starts) and whether the interval excludes 0."""
    va = np.asarray([x for x in a if x is not None and np.isfinite(x)], float)
    vb = np.asarray([x for x in b if x is not None and np.isfinite(x)], float)
    if va.size == 0 or vb.size == 0:
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": 0, "excludes_zero": False}
    rng = np.random.default_rng([seed, 0xD1FF])
    d = (va[rng.integers(0, va.size, (n_boot, va.size))].mean(axis=1) - vb[rng.integers(0, vb.size, (n_boot, vb.size))].mean(axis=1))
    lo, hi = np.percentile(d, [2.5, 97.5])
    return {"mean": float(va.mean() - vb.mean()), "lo": float(lo), "hi": float(hi), "n": int(min(va.size, vb.size)),
            "excludes_zero": bool(lo > 0 or hi < 0)}


def t_interval(values: Sequence[float], bounds: tuple[float | None, float | None] = (None, None)) -> dict[str, Any]:
    """{"mean", "lo", "hi", "n", "values"}: the mean of ``values`` (one per training run) and its
    95 % Student-t interval, mean -+ t(0.975, n - 1) sd / sqrt(n), clipped to ``bounds`` (the range
    the true mean can take: a count's mean is never below 0, so clipping keeps the coverage); no
    interval for n < 2."""
    from scipy.stats import t

    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    out: dict[str, Any] = {"mean": float(v.mean()) if v.size else float("nan"), "lo": float("nan"), "hi": float("nan"),
                           "n": int(v.size), "values": [float(x) for x in v]}
    if v.size >= 2:
        half = float(t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size))
        lo, hi = bounds
        out["lo"] = max(out["mean"] - half, lo) if lo is not None else out["mean"] - half
        out["hi"] = min(out["mean"] + half, hi) if hi is not None else out["mean"] + half
    return out


def _replicate_means(replicates: Sequence[Sequence[dict[str, Any]]], measure: str) -> list[float]:
    out = []
    for rolls in replicates:
        v = [r[measure] for r in rolls if r[measure] is not None and np.isfinite(r[measure])]
        out.append(float(np.mean(v)) if v else float("nan"))
    return out


def paired_difference(a: Sequence[Sequence[dict[str, Any]]], b: Sequence[Sequence[dict[str, Any]]],
                      measure: str = "pos_err_mm") -> dict[str, Any]:
    """The mean over replicates of d_r = m_r(a) - m_r(b) (replicate means of ``measure``, paired by
    replicate), its 95 % t interval and whether it excludes 0."""
    d = [x - y for x, y in zip(_replicate_means(a, measure), _replicate_means(b, measure))]
    out = t_interval(d)
    out["excludes_zero"] = bool(out["lo"] > 0 or out["hi"] < 0)  # False while there is no interval (NaN)
    return out


def summarise(per_subset: dict[str, list[list[dict[str, Any]]]], *, n_boot: int = 2000, seed: int = 0) -> dict[str, Any]:
    """``per_subset``: per subset, per replicate, its rollouts' measures. Per subset and measure: the
    mean and its interval (module doc); per subset the mean error curves over every rollout and
    their spread (the 25th-75th percentile band); the two differences the verdict rests on, and the
    basis of the intervals (``replicates``: K; ``interval``: "training runs" or "rollouts")."""
    k = min(len(v) for v in per_subset.values())
    if k < 1 or any(len(v) != k for v in per_subset.values()):
        raise ValueError("every subset needs the same number (>= 1) of replicates")
    if k >= 2:
        table = {name: {m: t_interval(_replicate_means(reps, m), RANGES[m]) for m in MEASURES} for name, reps in per_subset.items()}
        diff = paired_difference
    else:
        table = {name: {m: bootstrap_mean([r[m] for r in reps[0]], n_boot=n_boot, seed=seed) for m in MEASURES}
                 for name, reps in per_subset.items()}

        def diff(a, b):
            return difference([r["pos_err_mm"] for r in a[0]], [r["pos_err_mm"] for r in b[0]], n_boot=n_boot, seed=seed)
    curves = {}
    for name, reps in per_subset.items():
        rolls = [r for rep in reps for r in rep]
        for key in ("pos_curve_mm", "rot_curve_deg"):
            c = np.array([r[key] for r in rolls], float)
            curves.setdefault(name, {})[key] = {"mean": np.nanmean(c, axis=0).tolist(), "q25": np.nanpercentile(c, 25, axis=0).tolist(),
                                               "q75": np.nanpercentile(c, 75, axis=0).tolist()}
    diffs = {}
    if "low" in per_subset and "high" in per_subset:
        diffs["low_minus_high"] = diff(per_subset["low"], per_subset["high"])
    if "random_a" in per_subset and "random_b" in per_subset:
        diffs["random_a_minus_random_b"] = diff(per_subset["random_a"], per_subset["random_b"])
    return {"table": table, "curves": curves, "differences": diffs, "replicates": k,
            "interval": "training runs" if k >= 2 else "rollouts"}


def verdict(result: dict[str, Any]) -> str:
    """The report's first line (``result`` from :func:`summarise`): whether high and low separate
    and whether the control holds, and what the intervals are over; no threshold but the intervals'."""
    diffs = result["differences"]
    lh, ab = diffs.get("low_minus_high"), diffs.get("random_a_minus_random_b")
    if lh is None or ab is None:
        return "incomplete: the experiment needs all four subsets"
    sep = lh["excludes_zero"] and lh["mean"] > 0
    a = (f"the high-S policy tracks better than the low-S one (low - high position error {lh['mean']:.1f} mm, "
         f"95 % interval {lh['lo']:.1f} to {lh['hi']:.1f})" if sep else
         f"high and low do NOT separate (low - high position error {lh['mean']:.1f} mm, 95 % interval "
         f"{lh['lo']:.1f} to {lh['hi']:.1f}{', the wrong way' if lh['excludes_zero'] else ', includes 0'})")
    b = (f"the random control holds (A - B {ab['mean']:.1f} mm, interval {ab['lo']:.1f} to {ab['hi']:.1f} includes 0)"
         if not ab["excludes_zero"] else
         f"the random control FAILS: random A and B differ (A - B {ab['mean']:.1f} mm, interval {ab['lo']:.1f} to "
         f"{ab['hi']:.1f} excludes 0)" + (": two random training sets already give policies this far apart, which "
                                           "intervals over one policy's rollouts do not cover" if result["replicates"] < 2 else ""))
    basis = (f"95 % t intervals over {result['replicates']} training runs per subset, paired by initial weights"
             if result["replicates"] >= 2 else
             "one training run per subset: the intervals resample its rollouts and hold no training-run spread")
    return f"{a}; {b} ({basis})."
