"""A self-contained HTML report of a catalog: one file, every figure embedded as a data URI (the
histograms drawn as SVG directly, the replay plots as PNGs).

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
import json
import tempfile
from pathlib import Path
from typing import Any

from vista_core.catalog.query import summary_in, using
from vista_core.catalog.store import Catalog

THRESHOLDS = (("pre-training", 40.0), ("fine-tuning", 80.0))  # SelectionPolicy's defaults
SCORES = ("s_tc", "s_sr", "s_ef", "S")
SCORE_TITLES = {"s_tc": "s_tc: continuity", "s_sr": "s_sr: self-collision", "s_ef": "s_ef: execution fidelity",
                "S": "S: overall"}


def _img(src: str, alt: str, style: str = "max-width:100%") -> str:
    return f'<img alt="{html.escape(alt)}" style="{style}" src="{src}">'


def _score_rows(con, sv: str) -> dict[str, dict[str, list[float]]]:
    """Per embodiment, the non-null values of each score at score version ``sv``."""
    cols = ", ".join(f'list("{c}") FILTER (WHERE "{c}" IS NOT NULL)' for c in SCORES)
    rows = con.execute(f"SELECT embodiment, {cols} FROM scores WHERE score_version = ? GROUP BY 1 ORDER BY 1", [sv]).fetchall()
    return {r[0]: dict(zip(SCORES, r[1:])) for r in rows}


_COLORS = {"s_tc": "#9467bd", "s_sr": "#d62728", "s_ef": "#ff7f0e", "S": "#1f77b4", "S_cross": "#2ca02c"}


def _svg_histograms(panels: list[dict[str, Any]], cols: int, alt: str, pw: int = 300) -> str:
    """One SVG image (a data URI in an ``<img>``) of histograms over 0-100 in ten bins, ``cols``
    panels a row; each panel: ``title``, ``values``, ``color``, optional ``lines`` ((label, x), ...)
    and ``xlabel`` / ``ylabel``; ``pw`` a panel's width (px). Drawn directly (no plotting library:
    the report costs milliseconds, not seconds)."""
    ph, ml, mr, mt, mb = 200, 42, 10, 22, 34  # panel height and margins (px)
    rows = max(1, -(-len(panels) // cols))
    w, h = pw * min(cols, max(1, len(panels))), ph * rows
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
           'font-family="DejaVu Sans, Arial, sans-serif" font-size="10">', f'<rect width="{w}" height="{h}" fill="white"/>']
    for k, panel in enumerate(panels):
        x0, y0 = (k % cols) * pw, (k // cols) * ph
        counts = [0] * 10
        for v in panel["values"]:
            counts[min(9, max(0, int(float(v) // 10)))] += 1
        top = max(1, max(counts))
        step = max(1, -(-top // 4))  # about four y ticks, whole episodes
        top = step * -(-top // step)
        iw, ih = pw - ml - mr, ph - mt - mb
        sx, sy = (lambda x: x0 + ml + iw * x / 100.0), (lambda c: y0 + mt + ih * (1 - c / top))
        out.append(f'<text x="{x0 + ml + iw / 2:.1f}" y="{y0 + 14}" text-anchor="middle" font-size="11">{html.escape(panel["title"])}</text>')
        for t in range(0, top + 1, step):  # y grid and ticks
            out.append(f'<line x1="{sx(0):.1f}" x2="{sx(100):.1f}" y1="{sy(t):.1f}" y2="{sy(t):.1f}" stroke="#e5e5e5"/>'
                       f'<text x="{sx(0) - 4:.1f}" y="{sy(t) + 3:.1f}" text-anchor="end">{t}</text>')
        for b, c in enumerate(counts):
            if c:
                out.append(f'<rect x="{sx(10 * b) + 0.5:.1f}" y="{sy(c):.1f}" width="{iw / 10 - 1:.1f}" height="{sy(0) - sy(c):.1f}" '
                           f'fill="{panel["color"]}"><title>{10 * b}-{10 * b + 10}: {c}</title></rect>')
        for t in range(0, 101, 20):  # x axis
            out.append(f'<text x="{sx(t):.1f}" y="{sy(0) + 12:.1f}" text-anchor="middle">{t}</text>')
        out.append(f'<line x1="{sx(0):.1f}" x2="{sx(100):.1f}" y1="{sy(0):.1f}" y2="{sy(0):.1f}" stroke="#333"/>'
                   f'<line x1="{sx(0):.1f}" x2="{sx(0):.1f}" y1="{sy(0):.1f}" y2="{sy(top):.1f}" stroke="#333"/>')
        for label, x in panel.get("lines", ()):  # the label right of the line, or left of it near the edge
            tx, anchor = (sx(x) + 3, "start") if x <= 70 else (sx(x) - 3, "end")
            out.append(f'<line x1="{sx(x):.1f}" x2="{sx(x):.1f}" y1="{sy(0):.1f}" y2="{sy(top):.1f}" stroke="black" stroke-dasharray="4 3"/>'
                       f'<text x="{tx:.1f}" y="{sy(top) + 10:.1f}" font-size="9" text-anchor="{anchor}">{html.escape(label)}</text>')
        if panel.get("xlabel"):
            out.append(f'<text x="{x0 + ml + iw / 2:.1f}" y="{y0 + ph - 6}" text-anchor="middle">{html.escape(panel["xlabel"])}</text>')
        if panel.get("ylabel"):
            cy = y0 + mt + ih / 2
            out.append(f'<text x="{x0 + 11}" y="{cy:.1f}" text-anchor="middle" transform="rotate(-90 {x0 + 11} {cy:.1f})">'
                       f'{html.escape(panel["ylabel"])}</text>')
    out.append("</svg>")
    uri = "data:image/svg+xml;base64," + base64.b64encode("".join(out).encode()).decode()
    return _img(uri, alt)


def _histogram_grid(per: dict[str, dict[str, list[float]]]) -> str:
    """Rows: robots; columns: s_tc, s_sr, s_ef, S (0-100, ten bins)."""
    panels = [{"title": f"{emb}: {SCORE_TITLES[c]} (n={len(vals[c])})", "values": vals[c], "color": _COLORS[c],
               "xlabel": "score (0-100)" if i == len(per) - 1 else "", "ylabel": "episodes" if j == 0 else ""}
              for i, (emb, vals) in enumerate(per.items()) for j, c in enumerate(SCORES)]
    return _svg_histograms(panels, len(SCORES), "histograms of s_tc, s_sr, s_ef and S per robot")


def _cross_histogram(cross: list[float]) -> str:
    panel = {"title": f"S_cross: the mean S over robots (n={len(cross)})", "values": cross, "color": _COLORS["S_cross"],
             "lines": [(f"{name} {t:.0f}", t) for name, t in THRESHOLDS], "xlabel": "S_cross", "ylabel": "episodes"}
    return _svg_histograms([panel], 1, "histogram of S_cross", pw=460)


def _pct(k: int, n: int) -> str:
    return f"{k}/{n} ({100.0 * k / n:.0f} %)" if n else "0/0"


def report_data(catalog: Catalog, worst: int = 3) -> dict[str, Any]:
    """What the report and its summary show, read in one connection: ``summary``
    (:func:`~vista_core.catalog.query.summary`), ``score_version`` (the latest), ``per`` (each
    robot's score values), ``cross`` (S_cross values), ``failed`` (pre-check failures) and
    ``worst`` (the ``worst`` lowest-S rows per robot)."""
    from vista_core.catalog.select import latest_score_version_in

    def go(con):
        sv = latest_score_version_in(con)
        per = _score_rows(con, sv) if sv else {}
        cross = [r[0] for r in con.execute("SELECT S_cross FROM cross_scores WHERE score_version = ? AND S_cross IS NOT NULL",
                                           [sv]).fetchall()] if sv else []
        failed = con.execute("SELECT episode_id, format, reasons, details FROM episodes WHERE NOT precheck_passed "
                             "ORDER BY episode_id").fetchall()
        worst_rows = con.execute("""SELECT embodiment, episode_id, "S", s_tc, s_sr, s_ef, cause, diagnostics FROM (
            SELECT *, row_number() OVER (PARTITION BY embodiment ORDER BY "S", episode_id) AS k FROM scores
            WHERE score_version = ? AND "S" IS NOT NULL) WHERE k <= ? ORDER BY embodiment, "S" """, [sv, worst]).fetchall() if sv else []
        return {"summary": summary_in(con, catalog), "score_version": sv, "per": per, "cross": cross, "failed": failed,
                "worst": worst_rows, "worst_n": worst}

    return using(catalog, go)


def write_report(catalog: Catalog, out: Path, *, run: dict[str, Any] | None = None, worst: int = 3,
                 data: dict[str, Any] | None = None) -> Path:
    """Write ``out`` (one self-contained HTML file) for the catalog's latest score version
    (``data``: :func:`report_data`, read here when not given)."""
    from vista_core.replay.diagnostics import plot_replay

    data = data or report_data(catalog, worst)
    s, sv, worst = data["summary"], data["score_version"], data["worst_n"]
    per, cross, failed, worst_rows = data["per"], data["cross"], data["failed"], data["worst"]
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


def summary_markdown(catalog: Catalog, report: str | Path | None = None, data: dict[str, Any] | None = None) -> str:
    """The summary table (markdown) of the latest score version, with a link to ``report``
    (``data``: :func:`report_data`, read here when not given)."""
    data = data or report_data(catalog)
    s, sv = data["summary"], data["score_version"]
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
