"""A self-contained HTML report of a catalog (figures embedded as PNG data URIs).

Sections: run parameters, pre-check failures by reason, S histograms per embodiment and of S_cross
(like the paper's Fig. 5), the worst episodes per embodiment with their replay plots (when
diagnostics exist). ``summary_markdown`` renders the same summary table for a Prefect artifact.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path
from typing import Any

from vista_core.catalog.query import summary, using
from vista_core.catalog.store import Catalog


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _histograms(con, score_version: str | None) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    where = f"WHERE score_version = '{score_version}'" if score_version else ""
    per = con.execute(f'SELECT embodiment, list("S") FILTER (WHERE "S" IS NOT NULL) FROM scores {where} GROUP BY 1 ORDER BY 1').fetchall()
    cross = [r[0] for r in con.execute(f"SELECT S_cross FROM cross_scores {where}").fetchall() if r[0] is not None]
    panels = per + ([("S_cross", cross)] if cross else [])
    if not panels:
        return "<p>No scores yet.</p>"
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3), squeeze=False)
    for ax, (name, vals) in zip(axes[0], panels):
        ax.hist(vals, bins=10, range=(0, 100), color="tab:blue" if name != "S_cross" else "tab:green", edgecolor="white")
        ax.set_title(f"{name} (n={len(vals)})")
        ax.set_xlabel("score")
    fig.tight_layout()
    out = f'<img alt="score histograms" src="{_png(fig)}">'
    plt.close(fig)
    return out


def write_report(catalog: Catalog, out: Path, *, run: dict[str, Any] | None = None, worst: int = 3) -> Path:
    """Write ``out`` (HTML) for the catalog's latest score version; returns the path."""
    from vista_core.replay.diagnostics import plot_replay

    from vista_core.catalog.select import latest_score_version

    s = summary(catalog)
    sv = latest_score_version(catalog)
    def go(con):
        hist = _histograms(con, sv)
        worst_rows = con.execute("""SELECT embodiment, episode_id, "S", s_tc, s_sr, s_ef, cause, diagnostics FROM (
            SELECT *, row_number() OVER (PARTITION BY embodiment ORDER BY "S") AS k FROM scores
            WHERE score_version = ? AND "S" IS NOT NULL) WHERE k <= ? ORDER BY embodiment, "S" """, [sv, worst]).fetchall() if sv else []
        return hist, worst_rows

    hist, worst_rows = using(catalog, go)
    esc = html.escape
    parts = [f"<h1>VISTA validation report</h1><p>catalog <code>{esc(catalog.uri)}</code>"
             + (f", score version <code>{esc(sv)}</code>" if sv else "") + "</p>"]
    if run:
        parts.append("<h2>Run parameters</h2><pre>" + esc(json.dumps(run, indent=1, default=str)) + "</pre>")
    parts.append(f"<h2>Pre-check</h2><p>{s['episodes']} episodes: {s['precheck_passed']} passed, {s['precheck_failed']} failed.</p>")
    if s["reasons"]:
        parts.append("<table><tr><th>reason</th><th>episodes</th></tr>"
                     + "".join(f"<tr><td>{esc(k)}</td><td>{v}</td></tr>" for k, v in s["reasons"].items()) + "</table>")
    parts.append("<h2>Score distributions</h2>" + hist)
    parts.append("<h2>Summary</h2>" + _table(s, sv))
    if worst_rows:
        parts.append("<h2>Worst episodes</h2>")
        for emb, eid, S, tc, sr, ef, cause, diag in worst_rows:
            parts.append(f"<h3>{esc(emb)}: {esc(eid)} — S {S:.1f} (s_tc {tc:.1f}, s_sr {sr:.1f}, s_ef {ef:.1f})</h3><p>{esc(cause or '')}</p>")
            if diag and Path(diag).exists():
                png = Path(out).with_name(f"{Path(diag).stem}.png")
                plot_replay(Path(diag), png)
                parts.append(f'<img alt="replay" style="max-width:100%" src="{png.name}">')
    style = "body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 8px}"
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>VISTA report</title><style>{style}</style></head>"
                   f"<body>{''.join(parts)}</body></html>")
    return out


def _table(s: dict[str, Any], sv: str | None) -> str:
    rows = [r for r in s["scores"] if r["score_version"] == sv]
    cross = [r for r in s["cross"] if r["score_version"] == sv]
    body = "".join(f"<tr><td>{html.escape(r['embodiment'])}</td><td>{r['n']}</td><td>{r['mean_S']:.1f}</td><td>{r['median_S']:.1f}</td></tr>" for r in rows)
    body += "".join(f"<tr><td>S_cross</td><td>{r['n']}</td><td>{r['mean_S_cross']:.1f}</td><td>{r['median_S_cross']:.1f}</td></tr>" for r in cross)
    return "<table><tr><th>embodiment</th><th>episodes</th><th>mean S</th><th>median S</th></tr>" + body + "</table>"


def summary_markdown(catalog: Catalog, report: Path | None = None) -> str:
    from vista_core.catalog.select import latest_score_version

    s = summary(catalog)
    sv = latest_score_version(catalog)
    lines = [f"**{s['episodes']} episodes**: {s['precheck_passed']} passed the pre-check, {s['precheck_failed']} failed", ""]
    if s["reasons"]:
        lines += ["| reason | episodes |", "|---|---|"] + [f"| {k} | {v} |" for k, v in s["reasons"].items()] + [""]
    lines += ["| embodiment | n | mean S | median S |", "|---|---|---|---|"]
    lines += [f"| {r['embodiment']} | {r['n']} | {r['mean_S']:.1f} | {r['median_S']:.1f} |" for r in s["scores"] if r["score_version"] == sv]
    lines += [f"| S_cross | {r['n']} | {r['mean_S_cross']:.1f} | {r['median_S_cross']:.1f} |" for r in s["cross"] if r["score_version"] == sv]
    if report:
        lines += ["", f"Report: `{report}`"]
    return "\n".join(lines)
