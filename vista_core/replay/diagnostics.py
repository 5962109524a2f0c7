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
    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(diagnostics_table(result, emb), tmp)
    tmp.replace(path)  # atomic: never a half-written file under the final name
    return path


def plot_replay(parquet: Path, out: Path, params: ScoreParams | None = None) -> Path:
    """Desired vs reached TCP position per axis and arm, tracking errors, and the score timeline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow.parquet as pq

    p = params or ScoreParams()
    table = pq.read_table(parquet)
    meta = json.loads(table.schema.metadata[b"vista"])
    t = table.column("t_s").to_numpy()
    arms = meta["arms"]
    fig, axes = plt.subplots(5, len(arms), figsize=(6 * len(arms), 11), sharex=True, squeeze=False)
    for j, a in enumerate(arms):
        for i, c in enumerate(("x", "y", "z")):
            ax = axes[i, j]
            ax.plot(t, table.column(f"{a}_desired_{c}").to_numpy(), label="desired", color="tab:blue")
            ax.plot(t, table.column(f"{a}_reached_{c}").to_numpy(), label="reached", color="tab:orange", ls="--")
            ax.set_ylabel(f"{a} {c} (m)")
        axes[0, j].legend(loc="best", fontsize=8)
        axes[0, j].set_title(f"{a} arm")
        pe = table.column(f"{a}_pos_err_m").to_numpy()
        re_ = table.column(f"{a}_rot_err_deg").to_numpy()
        axes[3, j].plot(t, 1000 * pe, color="tab:red", label="position (mm)")
        axes[3, j].plot(t, re_, color="tab:purple", label="rotation (deg)")
        axes[3, j].set_ylabel("tracking error")
        axes[3, j].legend(loc="best", fontsize=8)
        s_ef_t = np.minimum(p.pos_curve(1000 * pe), p.rot_curve(re_))
        s_sr_t = p.collision(table.column("min_pair_distance_m").to_numpy())
        axes[4, j].plot(t, s_ef_t, label="fidelity g(err)")
        axes[4, j].plot(t, s_sr_t, label="self-collision")
        axes[4, j].set_ylim(-5, 105)
        axes[4, j].set_ylabel("score")
        axes[4, j].set_xlabel("time (s)")
        axes[4, j].legend(loc="best", fontsize=8)
    s = meta["scores"]
    fig.suptitle(f"{meta['episode_id']} on {meta['embodiment']}: s_tc {s['s_tc']:.1f}  s_sr {s['s_sr']:.1f}  "
                 f"s_ef {s['s_ef']:.1f}  S {s['S']:.1f}\nworst tracking: {meta['cause']}", fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
