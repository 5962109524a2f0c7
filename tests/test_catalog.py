"""Catalog storage: atomic parts, latest-row-per-key reads, DuckDB views, schema versioning."""

import json
from datetime import datetime, timedelta, timezone

import pytest

from vista_core.catalog.query import query, summary
from vista_core.catalog.store import Catalog, CatalogError

T0 = datetime(2026, 1, 1, tzinfo=timezone.utc)


def ep(eid, passed=True, h="h1", t=T0, reasons=()):
    return {"episode_id": eid, "source": "/x", "format": "fastumi_hdf5", "content_hash": h, "arms": ["right"], "n_samples": 100,
            "duration_s": 3.3, "precheck_passed": passed, "reasons": list(reasons), "details": [], "notes": [], "read_options": None,
            "s_tc": 100.0 if passed else None, "max_step_pos_m": 0.001 if passed else None, "max_step_rot_deg": 0.1 if passed else None,
            "sample_hz": 30.0 if passed else None, "run_id": "r", "ingested_at": t}


def sc(h, emb, S, sv="v1", t=T0):
    return {"episode_id": h, "content_hash": h, "embodiment": emb, "replay_hash": "rh", "score_version": sv, "scorer_version": "replay-1",
            "weights": [1.0, 1.0, 1.0], "max_step_pos_m": 0.01, "max_step_rot_deg": 1.0, "min_collision_dist_m": 0.05,
            "max_track_pos_err_m": 0.001, "max_track_rot_err_deg": 0.5, "s_tc": 100.0, "s_sr": 100.0, "s_ef": S, "S": S,
            "min_collision_pair": ["a", "b"], "best_clearance_m": None, "cause": "x", "control_hz": 50.0, "n_ticks": 10, "diagnostics": None,
            "error": None, "placement_mode": "home", "S_home": S, "S_placed": None, "placement_offset_m": [0.0, 0.0, 0.0],
            "placement_yaw_deg": 0.0, "retime_factor": None, "S_retimed": None, "home_raw": [0.05, 0.001, 0.5],
            "placed_raw": None, "retimed_raw": None, "run_id": "r", "scored_at": t}


def test_empty_catalog_reads_and_summarises(tmp_path):
    cat = Catalog(tmp_path / "c")
    assert cat.read("episodes").num_rows == 0
    s = summary(cat)
    assert s["episodes"] == 0 and s["scores"] == []
    assert json.loads((tmp_path / "c" / "catalog.json").read_text())["schema_version"] == 3


def test_latest_row_per_key_wins_and_nothing_half_written(tmp_path):
    cat = Catalog(tmp_path)
    cat.append("episodes", [ep("a"), ep("b", passed=False, reasons=["pose_gap"])], "run1")
    cat.append("episodes", [ep("a", h="h2", t=T0 + timedelta(seconds=5))], "run2")  # re-ingest of a changed episode
    rows = {r["episode_id"]: r for r in cat.read("episodes").to_pylist()}
    assert len(rows) == 2 and rows["a"]["content_hash"] == "h2"
    assert not list((tmp_path / "episodes").glob(".*"))  # no temporary files left behind
    assert cat.append("scores", [], "run3") is None  # nothing to write, nothing written


def test_cross_view_and_summary(tmp_path):
    cat = Catalog(tmp_path)
    cat.append("episodes", [ep("h1"), ep("h2"), ep("bad", passed=False, reasons=["non_finite"])], "r")
    cat.append("scores", [sc("h1", "rm75", 90.0), sc("h1", "acone", 60.0), sc("h2", "rm75", 30.0), sc("h2", "acone", 50.0)], "r")
    cat.append("scores", [sc("h1", "rm75", 80.0, t=T0 + timedelta(seconds=1))], "r2")  # same key again: replaces
    cross = {r["episode_id"]: r["S_cross"] for r in query(cat, "SELECT episode_id, S_cross FROM cross_scores").to_pylist()}
    assert cross == {"h1": pytest.approx(70.0), "h2": pytest.approx(40.0)}
    s = summary(cat)
    assert s["episodes"] == 3 and s["precheck_failed"] == 1 and s["reasons"] == {"non_finite": 1}
    assert {r["embodiment"]: r["n"] for r in s["scores"]} == {"acone": 2, "rm75": 2}


def test_schema_version_is_checked(tmp_path):
    Catalog(tmp_path)
    (tmp_path / "catalog.json").write_text(json.dumps({"schema_version": 99}))
    with pytest.raises(CatalogError, match="schema 99"):
        Catalog(tmp_path)
    with pytest.raises(CatalogError, match="no catalog"):
        Catalog(tmp_path / "missing", create=False)


def test_report_and_markdown(tmp_path):
    from vista_core.report.html import report_data, summary_markdown, write_report

    cat = Catalog(tmp_path / "c")
    cat.append("episodes", [ep("h1"), ep("h2"), ep("bad", passed=False, reasons=["non_finite"])], "r")
    cat.append("scores", [sc("h1", "rm75", 90.0), sc("h1", "acone", 60.0), sc("h2", "rm75", 30.0), sc("h2", "acone", 50.0)], "r")
    cat.append("scores", [sc("h1", "rm75", 20.0, sv="v2", t=T0 + timedelta(seconds=9)),
                          sc("h1", "acone", 40.0, sv="v2", t=T0 + timedelta(seconds=9))], "r2")
    out = write_report(cat, tmp_path / "report.html", run={"source": "/raw"})
    text = out.read_text()
    assert "Pre-check" in text and "non_finite" in text and "data:image/svg+xml;base64," in text and "/raw" in text
    assert "Worst episodes" in text and "score version <code>v2</code>" in text  # the latest version is reported
    # self-contained: every image is embedded; the summary comes first, the run parameters last and folded
    import re

    srcs = re.findall(r'<img[^>]*src="([^"]*)"', text)
    assert srcs and all(x.startswith(("data:image/png;base64,", "data:image/svg+xml;base64,")) for x in srcs)
    assert 'alt="histograms of s_tc, s_sr, s_ef and S per robot"' in text and 'alt="histogram of S_cross"' in text
    assert text.index("<h2>Summary</h2>") < text.index("Score distributions") < text.index("<details><summary>Run parameters")
    # per robot at v2: rm75 S 20 (h1), acone S 40 (h1) over 3 episodes; S_cross 30
    assert "S &ge; 40 (pre-training): 0/3 (0 %)" in text and "S &ge; 40 (pre-training): 1/3 (33 %)" in text
    assert "<td>bad</td>" in text  # a failed episode by name, with its reason
    md = summary_markdown(cat, out)
    assert "| rm75 | 1 | 20.0 | 20.0 |" in md and "| S_cross | 1 | 30.0 | 30.0 |" in md and str(out) in md
    # the flow reads the catalog once for both: the same report and the same summary
    data = report_data(cat)
    assert data["score_version"] == "v2" and data["summary"]["episodes"] == 3
    again = write_report(cat, tmp_path / "again.html", run={"source": "/raw"}, data=data)
    assert again.read_text() == text and summary_markdown(cat, out, data) == md


def test_report_histograms_count_each_score_into_its_ten_point_bin():
    import base64
    import re
    import xml.etree.ElementTree as ET

    from vista_core.report.html import _svg_histograms

    tag = _svg_histograms([{"title": "t", "values": [0.0, 5.0, 9.99, 10.0, 55.5, 99.9, 100.0, 100.0], "color": "#123456",
                            "lines": [("pre-training 40", 40.0), ("fine-tuning 80", 80.0)]}], 1, "h")
    svg = base64.b64decode(re.search(r'src="data:image/svg\+xml;base64,([^"]+)"', tag).group(1)).decode()
    ET.fromstring(svg)  # well-formed
    bins = re.findall(r"<title>(\d+)-(\d+): (\d+)</title>", svg)
    # 0, 5, 9.99 -> 0-10; 10 -> 10-20; 55.5 -> 50-60; 99.9 and both 100s -> 90-100 (the last bin is closed)
    assert [(int(a), int(c)) for a, _, c in bins] == [(0, 3), (10, 1), (50, 1), (90, 3)]
    assert svg.count('stroke-dasharray="4 3"') == 2 and "fine-tuning 80" in svg
    empty = base64.b64decode(re.search(r"base64,([^\"]+)", _svg_histograms([{"title": "none", "values": [], "color": "#000"}], 1, "e")).group(1))
    assert b"<title>" not in empty  # no bars, still a drawn (empty) panel


def test_known_state_describes_each_episode_by_its_newest_row(tmp_path):
    """An episode whose file changed has a row per content it had; what an ingest may skip is what
    was scored for the newest one (whichever order DuckDB reads the parts in)."""
    from vista_core.catalog.query import known_state

    cat = Catalog(tmp_path)
    # parts written in another order than the rows' times (the newest first), so neither file order
    # nor the order of a GROUP BY's output can stand in for "newest"
    cat.append("episodes", [ep("a", h="new2", t=T0 + timedelta(seconds=9))], "run3")
    cat.append("scores", [sc("new2", "rm75", 70.0), sc("new2", "acone", 60.0)], "run3")
    cat.append("episodes", [ep("a", h="old", t=T0), ep("b", h="hb", t=T0)], "run1")
    cat.append("scores", [sc("old", "rm75", 50.0)], "run1")
    cat.append("episodes", [ep("a", h="new", t=T0 + timedelta(seconds=5), passed=False, reasons=["pose_gap"])], "run2")
    known = known_state(cat)
    assert set(known) == {"a", "b"}
    a = known["a"]
    assert (a.content_hash, a.precheck_passed, a.reasons) == ("new2", True, ())
    assert a.scored == {("rm75", "rh"), ("acone", "rh")}
    assert known["b"].content_hash == "hb" and known["b"].scored == frozenset()
