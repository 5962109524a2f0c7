"""A self-contained HTML report of a catalog: one file, every figure embedded as a PNG data URI.

Sections, in reading order:

1. **Summary**: episodes, pre-check pass rate, per robot the share of episodes at or above the
   selection thresholds (S >= 40: pre-training, S >= 80: fine-tuning), the S_cross distribution.
2. **Score distributions**: histograms of s_tc, s_sr, s_ef and S per robot (like the paper's
   Fig. 5), and of S_cross.
3. **Pre-check failures**: every failed episode by name, with its reasons and details.
4. **Worst episodes** per robot: scores, cause, and the replay plot when diagnostics were kept.
5. **Run parameters**, folded.

``summary_markdown`` renders the summary table for a Prefect artifact.
"""

from __future__ import annotations

import base64
import html
import io
import json
import tempfile
from pathlib import Path
from typing import Any

from vista_core.catalog.query import summary, using
from vista_core.catalog.store import Catalog

THRESHOLDS = (("pre-training", 40.0), ("fine-tuning", 80.0))  # SelectionPolicy's defaults
SCORES = ("s_tc", "s_sr", "s_ef", "S")
SCORE_TITLES = {"s_tc": "s_tc: continuity", "s_sr": "s_sr: self-collision", "s_ef": "s_ef: execution fidelity",
                "S": "S: overall"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)  # laid out by tight_layout already: one draw, not two
    _plt().close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _img(src: str, alt: str, style: str = "max-width:100%") -> str:
    return f'<img alt="{html.escape(alt)}" style="{style}" src="{src}">'


def _score_rows(con, sv: str) -> dict[str, dict[str, list[float]]]:
    """Per embodiment, the non-null values of each score at score version ``sv``."""
    cols = ", ".join(f'list("{c}") FILTER (WHERE "{c}" IS NOT NULL)' for c in SCORES)
    rows = con.execute(f"SELECT embodiment, {cols} FROM scores WHERE score_version = ? GROUP BY 1 ORDER BY 1", [sv]).fetchall()
    return {r[0]: dict(zip(SCORES, r[1:])) for r in rows}


def _histogram_grid(per: dict[str, dict[str, list[float]]]) -> str:
    """Rows: robots; columns: s_tc, s_sr, s_ef, S (0-100, ten bins)."""
    plt = _plt()
    fig, axes = plt.subplots(len(per), len(SCORES), figsize=(3.2 * len(SCORES), 2.4 * len(per)), squeeze=False)
    colors = {"s_tc": "tab:purple", "s_sr": "tab:red", "s_ef": "tab:orange", "S": "tab:blue"}
    for i, (emb, vals) in enumerate(per.items()):
        for j, c in enumerate(SCORES):
            ax = axes[i][j]
            ax.hist(vals[c], bins=10, range=(0, 100), color=colors[c], edgecolor="white")
            ax.set_title(f"{emb}: {SCORE_TITLES[c]} (n={len(vals[c])})", fontsize=9)
            ax.set_xlim(0, 100)
            if i == len(per) - 1:
                ax.set_xlabel("score (0-100)")
            if j == 0:
                ax.set_ylabel("episodes")
    fig.tight_layout()
    return _img(_png(fig), "histograms of s_tc, s_sr, s_ef and S per robot")


def _cross_histogram(cross: list[float]) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 2.4))
    ax.hist(cross, bins=10, range=(0, 100), color="tab:green", edgecolor="white")
    for name, t in THRESHOLDS:
        ax.axvline(t, color="k", ls="--", lw=1)
        ax.text(t, ax.get_ylim()[1] * 0.95, f" {name} {t:.0f}", fontsize=8, va="top")
    ax.set_xlim(0, 100)
    ax.set_title(f"S_cross: the mean S over robots (n={len(cross)})", fontsize=9)
    ax.set_xlabel("S_cross")
    ax.set_ylabel("episodes")
    fig.tight_layout()
    return _img(_png(fig), "histogram of S_cross")


def _pct(k: int, n: int) -> str:
    return f"{k}/{n} ({100.0 * k / n:.0f} %)" if n else "0/0"


def write_report(catalog: Catalog, out: Path, *, run: dict[str, Any] | None = None, worst: int = 3) -> Path:
    """Write ``out`` (one self-contained HTML file) for the catalog's latest score version."""
    from vista_core.catalog.select import latest_score_version
    from vista_core.replay.diagnostics import plot_replay

    s = summary(catalog)
    sv = latest_score_version(catalog)

    def go(con):
        per = _score_rows(con, sv) if sv else {}
        cross = [r[0] for r in con.execute("SELECT S_cross FROM cross_scores WHERE score_version = ? AND S_cross IS NOT NULL",
                                           [sv]).fetchall()] if sv else []
        failed = con.execute("SELECT episode_id, format, reasons, details FROM episodes WHERE NOT precheck_passed "
                             "ORDER BY episode_id").fetchall()
        worst_rows = con.execute("""SELECT embodiment, episode_id, "S", s_tc, s_sr, s_ef, cause, diagnostics FROM (
            SELECT *, row_number() OVER (PARTITION BY embodiment ORDER BY "S", episode_id) AS k FROM scores
            WHERE score_version = ? AND "S" IS NOT NULL) WHERE k <= ? ORDER BY embodiment, "S" """, [sv, worst]).fetchall() if sv else []
        return per, cross, failed, worst_rows

    per, cross, failed, worst_rows = using(catalog, go)
    esc = html.escape
    n = s["episodes"]
    parts = [f"<h1>VISTA validation report</h1><p class='sub'>catalog <code>{esc(catalog.uri)}</code>"
             + (f", score version <code>{esc(sv)}</code>" if sv else "") + "</p>"]

    # 1. summary
    rows = [f"<tr><th>episodes</th><td>{n}</td></tr>",
            f"<tr><th>passed the pre-check</th><td>{_pct(s['precheck_passed'], n)}</td></tr>"]
    for emb, vals in per.items():
        S = vals["S"]
        rates = ", ".join(f"S &ge; {t:.0f} ({name}): {_pct(sum(v >= t for v in S), n)}" for name, t in THRESHOLDS)
        mean = f"mean S {sum(S) / len(S):.1f}, " if S else ""
        rows.append(f"<tr><th>{esc(emb)}</th><td>{mean}{rates}</td></tr>")
    if cross:
        cs = sorted(cross)
        q = lambda f: cs[min(len(cs) - 1, int(f * (len(cs) - 1) + 0.5))]  # noqa: E731 (nearest-rank quantile)
        rates = ", ".join(f"S_cross &ge; {t:.0f}: {_pct(sum(v >= t for v in cs), n)}" for _, t in THRESHOLDS)
        rows.append(f"<tr><th>S_cross</th><td>min {cs[0]:.1f}, median {q(0.5):.1f}, max {cs[-1]:.1f}; {rates}</td></tr>")
    if s["replay_errors"]:
        rows.append(f"<tr><th>replays that could not run</th><td>{len(s['replay_errors'])}</td></tr>")
    parts.append("<h2>Summary</h2><table class='kv'>" + "".join(rows) + "</table>")
    if cross:
        parts.append(_cross_histogram(cross))

    # 2. distributions
    parts.append("<h2>Score distributions</h2>")
    parts.append(_histogram_grid(per) if per else "<p>No scores yet.</p>")

    # 3. pre-check failures
    parts.append(f"<h2>Pre-check failures ({len(failed)})</h2>")
    if failed:
        parts.append("<table><tr><th>episode</th><th>format</th><th>reasons</th><th>details</th></tr>" + "".join(
            f"<tr><td>{esc(eid)}</td><td>{esc(fmt or '')}</td><td>{esc(', '.join(reasons or []))}</td>"
            f"<td>{'<br>'.join(esc(d) for d in (details or []))}</td></tr>" for eid, fmt, reasons, details in failed) + "</table>")
    else:
        parts.append("<p>None.</p>")
    if s["replay_errors"]:
        parts.append("<h3>Replays that could not run</h3><table><tr><th>episode</th><th>robot</th><th>error</th></tr>" + "".join(
            f"<tr><td>{esc(r['episode_id'])}</td><td>{esc(r['embodiment'])}</td><td>{esc(r['error'])}</td></tr>"
            for r in s["replay_errors"]) + "</table>")

    # 4. worst episodes
    if worst_rows:
        parts.append(f"<h2>Worst episodes (lowest S, {worst} per robot)</h2>")
        with tempfile.TemporaryDirectory() as tmp:
            for emb, eid, S, tc, sr, ef, cause, diag in worst_rows:
                parts.append(f"<h3>{esc(emb)}: {esc(eid)} &mdash; S {S:.1f} (s_tc {tc:.1f}, s_sr {sr:.1f}, s_ef {ef:.1f})</h3>"
                             f"<p>{esc(cause or '')}</p>")
                if diag and Path(diag).exists():
                    png = plot_replay(Path(diag), Path(tmp) / "replay.png")
                    src = "data:image/png;base64," + base64.b64encode(png.read_bytes()).decode()
                    parts.append(_img(src, f"replay of {eid} on {emb}"))
                else:
                    parts.append("<p class='sub'>no replay plot: ingest with diagnostics kept "
                                 "(<code>vista ingest --diagnostics</code>) to see one</p>")

    # 5. run parameters, folded
    if run:
        parts.append("<details><summary>Run parameters</summary><pre>"
                     + esc(json.dumps(run, indent=1, default=str)) + "</pre></details>")
    style = ("body{font-family:sans-serif;max-width:1300px;margin:auto;padding:0 1em}table{border-collapse:collapse;margin:.5em 0}"
             "td,th{border:1px solid #ccc;padding:3px 8px;text-align:left;vertical-align:top}.kv th{background:#f4f4f4}"
             ".sub{color:#555}details{margin:2em 0}summary{cursor:pointer;font-weight:bold}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>VISTA report</title><style>{style}</style></head>"
                   f"<body>{''.join(parts)}</body></html>")
    return out


def summary_markdown(catalog: Catalog, report: str | Path | None = None) -> str:
    from vista_core.catalog.select import latest_score_version

    s = summary(catalog)
    sv = latest_score_version(catalog)
    lines = [f"**{s['episodes']} episodes**: {s['precheck_passed']} passed the pre-check, {s['precheck_failed']} failed", ""]
    if s["reasons"]:
        lines += ["| reason | episodes |", "|---|---|"] + [f"| {k} | {v} |" for k, v in s["reasons"].items()] + [""]
    lines += ["| embodiment | n | mean S | median S |", "|---|---|---|---|"]
    lines += [f"| {r['embodiment']} | {r['n']} | {r['mean_S']:.1f} | {r['median_S']:.1f} |" for r in s["scores"]
              if r["score_version"] == sv and r["n"]]
    lines += [f"| S_cross | {r['n']} | {r['mean_S_cross']:.1f} | {r['median_S_cross']:.1f} |" for r in s["cross"]
              if r["score_version"] == sv and r["n"]]
    if report:
        lines += ["", f"Report: [{Path(str(report)).name}]({report})" if "://" in str(report) else f"Report: `{report}`"]
    return "\n".join(lines)
