"""The experiment's report: one self-contained HTML file (every figure an SVG data URI, like the
validation report) and the JSON summary it is drawn from.

Sections, in order: the verdict (first line), the table (per subset: mean and 95 % bootstrap
interval of each measure: over the training runs with replicates, over one policy's rollouts
without), error over normalised task progress (the paper's failure-analysis
figure: mean and 25th-75th percentile band per subset), the re-scoring of the low and high
subsets on the other robots (the paper's cross-embodiment figure), what the subsets hold by
ground truth (a synthetic corpus), and the run's parameters.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import Any

from vista_core import atomic
from vista_core.experiment.measures import MEASURES, TITLES
from vista_core.report.html import _img, _svg_histograms

COLORS = {"low": "#d62728", "high": "#2ca02c", "random_a": "#1f77b4", "random_b": "#9467bd"}
NAMES = {"low": "low S", "high": "high S", "random_a": "random A", "random_b": "random B"}


def _fmt(v: float, measure: str) -> str:
    if v != v:  # NaN
        return "–"
    return f"{v:.2f}" if measure == "within_share" else f"{v:.1f}"


def _curves_svg(curves: dict[str, Any], key: str, title: str, ylabel: str, w: int = 460, h: int = 260) -> str:
    ml, mr, mt, mb = 48, 10, 24, 36
    iw, ih = w - ml - mr, h - mt - mb
    vals = [v for c in curves.values() for v in c[key]["q75"] + c[key]["mean"] if v == v]
    top = max(vals) * 1.05 if vals and max(vals) > 0 else 1.0
    sx = lambda x: ml + iw * x  # noqa: E731
    sy = lambda y: mt + ih * (1 - y / top)  # noqa: E731
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
           'font-family="DejaVu Sans, Arial, sans-serif" font-size="10">', f'<rect width="{w}" height="{h}" fill="white"/>',
           f'<text x="{ml + iw / 2}" y="15" text-anchor="middle" font-size="11">{html.escape(title)}</text>']
    for t in range(5):
        y = top * t / 4
        out.append(f'<line x1="{sx(0):.1f}" x2="{sx(1):.1f}" y1="{sy(y):.1f}" y2="{sy(y):.1f}" stroke="#e5e5e5"/>'
                   f'<text x="{sx(0) - 4:.1f}" y="{sy(y) + 3:.1f}" text-anchor="end">{y:.3g}</text>')
    for t in range(6):
        out.append(f'<text x="{sx(t / 5):.1f}" y="{sy(0) + 12:.1f}" text-anchor="middle">{t / 5:.1f}</text>')
    for name, c in curves.items():
        m, lo, hi = c[key]["mean"], c[key]["q25"], c[key]["q75"]
        n = len(m)
        xs = [(b + 0.5) / n for b in range(n)]
        ok = [i for i in range(n) if m[i] == m[i] and lo[i] == lo[i] and hi[i] == hi[i]]
        if not ok:
            continue
        band = [f"{sx(xs[i]):.1f},{sy(hi[i]):.1f}" for i in ok] + [f"{sx(xs[i]):.1f},{sy(lo[i]):.1f}" for i in reversed(ok)]
        out.append(f'<polygon points="{" ".join(band)}" fill="{COLORS.get(name, "#777")}" fill-opacity="0.15" stroke="none"/>')
        line = " ".join(f"{sx(xs[i]):.1f},{sy(m[i]):.1f}" for i in ok)
        out.append(f'<polyline points="{line}" fill="none" stroke="{COLORS.get(name, "#777")}" stroke-width="2"/>')
    for j, name in enumerate(curves):
        out.append(f'<rect x="{sx(0) + 8 + 90 * j:.1f}" y="{mt + 4}" width="10" height="10" fill="{COLORS.get(name, "#777")}"/>'
                   f'<text x="{sx(0) + 22 + 90 * j:.1f}" y="{mt + 13}">{html.escape(NAMES.get(name, name))}</text>')
    out.append(f'<line x1="{sx(0)}" x2="{sx(1)}" y1="{sy(0)}" y2="{sy(0)}" stroke="#333"/>'
               f'<line x1="{sx(0)}" x2="{sx(0)}" y1="{sy(0)}" y2="{sy(top)}" stroke="#333"/>'
               f'<text x="{ml + iw / 2}" y="{h - 6}" text-anchor="middle">normalised task progress</text>'
               f'<text x="11" y="{mt + ih / 2}" text-anchor="middle" transform="rotate(-90 11 {mt + ih / 2})">{html.escape(ylabel)}</text>'
               "</svg>")
    uri = "data:image/svg+xml;base64," + base64.b64encode("".join(out).encode()).decode()
    return _img(uri, title)


def write_report(summary: dict[str, Any], out_dir: Path) -> tuple[Path, Path]:
    """Write ``report.html`` and ``summary.json`` into ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    esc = html.escape
    res = summary["result"]
    p = summary["parameters"]
    parts = [f"<p class='verdict'><b>{esc(summary['verdict'])}</b></p>",
             f"<h1>Score-controlled experiment on {esc(p['embodiment'])}</h1>",
             f"<p class='sub'>catalog <code>{esc(p['catalog'])}</code>, {p['n']} episodes per subset, "
             f"{summary['rollouts_per_policy']} closed-loop rollouts per policy from held-out starts, preset "
             f"<code>{esc(p['preset'])}</code>, {p['steps']} training steps each; {res['replicates']} training "
             f"run{'s' if res['replicates'] != 1 else ''} per subset (replicate r of every subset from the same initial "
             "weights; the random subsets drawn afresh in each)</p>"]
    d = res["differences"]
    reps = res["replicates"] >= 2
    rows = "".join(f"<tr><th>{esc(k.replace('_', ' '))} (position error, mm)</th><td>{v['mean']:.1f}</td>"
                   f"<td>{v['lo']:.1f} to {v['hi']:.1f}</td><td>{'yes' if v['excludes_zero'] else 'no'}</td>"
                   + (f"<td>{', '.join(f'{x:.1f}' for x in v['values'])}</td>" if reps else "") + "</tr>"
                   for k, v in d.items())
    basis = ("95 % t interval over the training runs, paired by replicate" if reps else
             "95 % bootstrap interval over the rollouts of one training run each: no training-run spread")
    parts.append(f"<h2>Differences of the means</h2><p class='sub'>{basis}</p><table><tr><th></th><th>mean</th>"
                 "<th>95 % interval</th><th>excludes 0</th>" + ("<th>per replicate</th>" if reps else "") + f"</tr>{rows}</table>")
    head = "".join(f"<th>{esc(NAMES[s])}</th>" for s in res["table"])
    body = []
    for m in MEASURES:
        cells = "".join(f"<td>{_fmt(res['table'][s][m]['mean'], m)} <span class='ci'>[{_fmt(res['table'][s][m]['lo'], m)}, "
                        f"{_fmt(res['table'][s][m]['hi'], m)}]</span></td>" for s in res["table"])
        body.append(f"<tr><th>{esc(TITLES[m])}</th>{cells}</tr>")
    subset_s = "".join(f"<td>{summary['subsets'][s]['S_mean']:.1f}</td>" for s in res["table"])
    body.append(f"<tr><th>mean S of the training episodes</th>{subset_s}</tr>")
    parts.append("<h2>Per subset (mean " + ("[95 % t interval over the training runs]" if reps else
                                            "[95 % bootstrap interval over rollouts]") + ")</h2>"
                 f"<table><tr><th>measure</th>{head}</tr>{''.join(body)}</table>")
    parts.append("<h2>Desired against reached over task progress</h2><div class='figs'>"
                 + _curves_svg(res["curves"], "pos_curve_mm", "position error: desired vs reached", "mm")
                 + _curves_svg(res["curves"], "rot_curve_deg", "rotation error: desired vs reached", "deg") + "</div>"
                 "<p class='sub'>lines: the mean over the rollouts of every training run; bands: the 25th-75th percentile.</p>")
    cross = summary.get("cross_embodiment") or {}
    if cross:
        panels = [{"title": f"{robot}: {NAMES[s]} subset (n={len(vals)})", "values": vals, "color": COLORS[s],
                   "xlabel": "S" if i == len(cross) - 1 else "", "ylabel": "episodes" if j == 0 else ""}
                  for i, (robot, by) in enumerate(cross.items()) for j, (s, vals) in enumerate(by.items())]
        parts.append("<h2>The low and high subsets re-scored on other robots</h2>"
                     + _svg_histograms(panels, 2, "S of the low and high subsets on the other robots")
                     + "<table><tr><th>robot</th><th>mean S, low subset</th><th>mean S, high subset</th></tr>"
                     + "".join(f"<tr><th>{esc(r)}</th>" + "".join(f"<td>{(sum(v) / len(v)) if v else float('nan'):.1f}</td>"
                                                                  for v in by.values()) + "</tr>" for r, by in cross.items())
                     + "</table>")
    truth = {s: v["truth"] for s, v in summary["subsets"].items() if v.get("truth")}
    if truth:
        kinds = sorted({k for t in truth.values() for k in t})
        parts.append("<h2>What the subsets hold (the corpus's ground truth" + (", mean per training set" if reps else "")
                     + ")</h2><table><tr><th>subset</th>"
                     + "".join(f"<th>{esc(k)}</th>" for k in kinds) + "</tr>"
                     + "".join(f"<tr><th>{esc(NAMES[s])}</th>" + "".join(f"<td>{t.get(k, 0):g}</td>" for k in kinds) + "</tr>"
                               for s, t in truth.items()) + "</table>")
    parts.append("<h2>Run parameters</h2><pre>" + esc(json.dumps(p, indent=1, sort_keys=True)) + "</pre>")
    style = ("body{font-family:DejaVu Sans,Arial,sans-serif;margin:24px;max-width:1100px;color:#222}"
             "table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ddd;padding:4px 8px;text-align:left}"
             ".ci{color:#777;font-size:90%}.sub{color:#555}.verdict{font-size:115%;padding:8px;background:#f4f4f4}"
             ".figs img{margin-right:12px}")
    text = (f"<!doctype html><html><head><meta charset='utf-8'><title>VISTA score-controlled experiment</title>"
            f"<style>{style}</style></head><body>{''.join(parts)}</body></html>")
    page = out_dir / "report.html"
    atomic.write_text(page, text)
    js = out_dir / "summary.json"
    atomic.write_text(js, json.dumps(summary, indent=1, default=str))
    return page, js
