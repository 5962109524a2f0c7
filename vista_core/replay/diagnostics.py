"""Per-tick replay diagnostics: a Parquet table per (episode, embodiment), and its plot.

Columns: ``t_s``; per driven arm ``<arm>_desired_{x,y,z,qw,qx,qy,qz}`` and ``<arm>_reached_...``
(robot frame, m / quaternion wxyz), ``<arm>_pos_err_m``, ``<arm>_rot_err_deg``; per actuated arm
joint ``pos_util_<joint>`` (|q - mid| / half range, 1 = at a limit) and ``vel_util_<joint>``
(|qdot| / v_max); ``min_pair_distance_m`` and ``min_pair`` (the closest bodies, "a|b", empty
beyond the cutoff); ``ik_converged``. File metadata holds the episode id,
embodiment, scores and cause.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from vista_core import atomic
from vista_core.scoring.aggregate import ScoreParams

_POSE = ("x", "y", "z", "qw", "qx", "qy", "qz")


def safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_")


def diagnostics_table(result, emb) -> "pyarrow.Table":  # noqa: F821
    import pyarrow as pa

    d = result.diagnostics
    cols: dict[str, Any] = {"t_s": d["t_s"]}
    arms = [k[: -len("_desired")] for k in d if k.endswith("_desired")]
    for a in arms:
        for kind in ("desired", "reached"):
            for i, c in enumerate(_POSE):
                cols[f"{a}_{kind}_{c}"] = d[f"{a}_{kind}"][:, i]
        cols[f"{a}_pos_err_m"] = d[f"{a}_pos_err_m"]
        cols[f"{a}_rot_err_deg"] = d[f"{a}_rot_err_deg"]
    m = emb.model
    q = d["qpos"]
    dt = 1.0 / result.control_hz
    qdot = np.vstack([np.zeros((1, q.shape[1])), np.diff(q, axis=0) / dt])
    for a in arms:
        arm = emb.arms[a]
        for name, qa, da in zip(arm.joint_names, arm.qpos_adr, arm.dof_adr):
            j = m.dof_jntid[da]
            lo, hi = m.jnt_range[j]
            cols[f"pos_util_{name}"] = np.abs(q[:, qa] - (lo + hi) / 2) / ((hi - lo) / 2)
            cols[f"vel_util_{name}"] = np.abs(qdot[:, qa]) / emb.velocity_limit[da]
    cols["min_pair_distance_m"] = d["min_pair_distance_m"]
    cols["min_pair"] = pa.array(d["min_pair"].tolist()).dictionary_encode()
    cols["ik_converged"] = d["ik_converged"]
    table = pa.table(cols)
    meta = {"episode_id": result.episode_id, "embodiment": result.embodiment, "arms": arms,
            "scores": {k: getattr(result, k) for k in ("s_tc", "s_sr", "s_ef", "S")}, "cause": result.cause,
            "control_hz": result.control_hz}
    return table.replace_schema_metadata({"vista": json.dumps(meta)})


def write_diagnostics(result, emb, folder: Path) -> Path:
    import pyarrow.parquet as pq

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{safe_name(result.episode_id)}__{result.embodiment}.parquet"
    with atomic.replacing(path) as tmp:  # never a half-written file under the final name
        pq.write_table(diagnostics_table(result, emb), tmp)
    return path


def plot_replay(parquet: Path, out: Path, params: ScoreParams | None = None) -> Path:
    """A replay at a glance: per arm, desired vs reached TCP position per axis, the tracking errors,
    and every joint's position and velocity utilisation (1 = at its limit: the joint named in a
    "velocity-limited" or "joint limit" cause stands out); across both arms, the self-collision
    distance with the closest pair named where it is closest, and the per-tick scores."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow.parquet as pq

    p = params or ScoreParams()
    table = pq.read_table(parquet)
    meta = json.loads(table.schema.metadata[b"vista"])
    t = table.column("t_s").to_numpy()
    arms = meta["arms"]
    names = table.column_names
    fig = plt.figure(figsize=(6.5 * len(arms), 15))
    grid = fig.add_gridspec(7, len(arms), height_ratios=[1, 1, 1, 1, 1.4, 1.2, 1.1])
    for j, a in enumerate(arms):
        for i, c in enumerate(("x", "y", "z")):
            ax = fig.add_subplot(grid[i, j])
            ax.plot(t, table.column(f"{a}_desired_{c}").to_numpy(), label="desired", color="tab:blue")
            ax.plot(t, table.column(f"{a}_reached_{c}").to_numpy(), label="reached", color="tab:orange", ls="--")
            ax.set_ylabel(f"{a} {c} (m)")
            if i == 0:
                ax.legend(loc="best", fontsize=8)
                ax.set_title(f"{a} arm")
        ax = fig.add_subplot(grid[3, j])
        pe = table.column(f"{a}_pos_err_m").to_numpy()
        re_ = table.column(f"{a}_rot_err_deg").to_numpy()
        ax.plot(t, 1000 * pe, color="tab:red", label="position (mm)")
        ax.plot(t, re_, color="tab:purple", label="rotation (deg)")
        ax.set_ylabel("tracking error")
        ax.legend(loc="best", fontsize=8)
        ax = fig.add_subplot(grid[4, j])
        joints = [n[len("vel_util_"):] for n in names if n.startswith("vel_util_") and n[len("vel_util_"):].startswith(a)]
        colors = plt.cm.tab10(np.linspace(0, 1, max(len(joints), 1)))
        for col, jn in zip(colors, joints):
            ax.plot(t, table.column(f"vel_util_{jn}").to_numpy(), color=col, lw=1.2, label=jn.replace(f"{a}_", ""))
            ax.plot(t, table.column(f"pos_util_{jn}").to_numpy(), color=col, lw=0.8, ls=":")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_ylim(0, 1.1)
        ax.set_ylabel("joint utilisation\n(solid: speed, dotted: position)")
        ax.legend(loc="upper left", fontsize=7, ncol=2)
    ax = fig.add_subplot(grid[5, :])
    dist = table.column("min_pair_distance_m").to_numpy()
    pairs = table.column("min_pair").to_pylist()
    ax.plot(t, 1000 * dist, color="tab:green", label="closest self-collision pair")
    ax.axhline(1000 * p.collision.d_col_max, color="tab:green", ls=":", lw=0.8)
    ax.axhline(1000 * p.collision.d_col_min, color="tab:red", ls=":", lw=0.8)
    k = int(np.argmin(dist))
    if pairs[k]:
        ax.annotate(pairs[k].replace("|", " - "), (t[k], 1000 * dist[k]), xytext=(10, 15), textcoords="offset points",
                    arrowprops={"arrowstyle": "->"}, fontsize=9)
    ax.set_ylabel("distance (mm)")
    ax.legend(loc="upper right", fontsize=8)
    ax = fig.add_subplot(grid[6, :])
    for a in arms:
        pe, re_ = table.column(f"{a}_pos_err_m").to_numpy(), table.column(f"{a}_rot_err_deg").to_numpy()
        ax.plot(t, np.minimum(p.pos_curve(1000 * pe), p.rot_curve(re_)), label=f"{a} fidelity g(err)")
    ax.plot(t, p.collision(dist), label="self-collision")
    ax.set_ylim(-5, 105)
    ax.set_ylabel("score")
    ax.set_xlabel("time (s)")
    ax.legend(loc="lower left", fontsize=8)
    s = meta["scores"]
    fig.suptitle(f"{meta['episode_id']} on {meta['embodiment']}: s_tc {s['s_tc']:.1f}  s_sr {s['s_sr']:.1f}  "
                 f"s_ef {s['s_ef']:.1f}  S {s['S']:.1f}\ncause: {meta['cause']}", fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out
