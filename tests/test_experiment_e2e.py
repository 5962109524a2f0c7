"""`vista experiment score-controlled` end to end on a small strained corpus: synthesised (UMI
zarr with its ground truth), scored on rm75 and acone, then the experiment through its CLI (a
Prefect flow on the test session's server): four exports, four training runs, closed-loop
rollouts, the report in headless Chromium, and a re-run that re-uses every stage."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import score_into_catalog
from test_report_browser import CHECK, CHROMIUM, chromium

pytestmark = pytest.mark.slow
BIN = Path(sys.executable).parent


def vista(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "VISTA_PROGRESS": "0"}
    return subprocess.run([str(BIN / "vista"), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    root = tmp_path_factory.mktemp("experiment")
    p = vista("synth", "corpus", "--strained", "rm75", "--episodes", "14", "--size", "16", cwd=root)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "none 7, posture 2, reach 3, speed 2" in p.stdout
    cat, _ = score_into_catalog(root / "corpus", root / "catalog", ("rm75", "acone"))
    args = ("experiment", "score-controlled", "catalog", "--out", "exp", "--n", "4", "--rollouts", "3", "--steps", "20",
            "--batch-size", "8", "--rollout-s", "1", "--other-robots", "acone", "--json")
    t0 = time.perf_counter()
    p = vista(*args, cwd=root)
    first_s = time.perf_counter() - t0
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    assert " ERROR " not in p.stderr and "Traceback" not in p.stderr
    return root, args, json.loads(p.stdout.strip().splitlines()[-1]), first_s


def test_every_measure_for_all_four_subsets(experiment):
    root, _, s, _ = experiment
    truth = json.loads((root / "corpus" / "ground_truth.json").read_text())["episodes"]
    table = s["result"]["table"]
    assert list(table) == ["low", "high", "random_a", "random_b"]
    for name, row in table.items():
        assert set(row) == {"pos_err_mm", "rot_err_deg", "pos_err_max_mm", "within_share", "s_ef", "S", "ik_failures", "clamps"}
        for m in row.values():
            assert m["n"] == 3 and m["lo"] <= m["mean"] <= m["hi"]
        curves = s["result"]["curves"][name]
        assert len(curves["pos_curve_mm"]["mean"]) == 20 and len(curves["rot_curve_deg"]["q75"]) == 20
    held = set(s["heldout"])
    assert len(held) == 3
    for name, sub in s["subsets"].items():
        assert len(sub["episodes"]) == 4 and not held & set(sub["episodes"])
        assert sum(sub["truth"].values()) == 4  # every training episode's ground truth found
        assert sub["truth"] == {k: v for k, v in _kinds(truth, sub["episodes"]).items()}
    assert max(s["subsets"]["low"]["S"]) <= min(s["subsets"]["high"]["S"])
    assert s["subsets"]["high"]["truth"] == {"none": 4}  # the 4 highest S of this corpus are all unstrained
    assert set(s["verdict"].split(";")[0].split()[:3]) & {"high-S", "high"}  # the first line says which way
    assert set(s["result"]["differences"]) == {"low_minus_high", "random_a_minus_random_b"}
    # re-scored on acone: the catalog's own S for these episodes
    assert sorted(s["cross_embodiment"]["acone"]) == ["high", "low"]
    assert all(len(v) == 4 for v in s["cross_embodiment"]["acone"].values())
    # each policy trained the same steps from the same initial weights (a fresh model from the seed)
    assert {t["steps"] for t in s["training"].values()} == {20}


def _kinds(truth, ids):
    out = {}
    for e in ids:
        k = truth[e]["kind"]
        out[k] = out.get(k, 0) + 1
    return out


def test_the_report_renders_with_every_image(experiment, tmp_path):
    root, _, s, _ = experiment
    page = Path(s["report"])
    text = page.read_text()
    assert re.search(r'<img[^>]*src="(?!data:)', text) is None
    assert text.index(s["verdict"].split(" (")[0]) < text.index("<h1>")  # the verdict is the first line
    if CHROMIUM is None:
        pytest.skip("Chromium is not installed (scripts/setup-env installs it)")
    checked = tmp_path / "checked.html"
    checked.write_text(text.replace("</body>", CHECK + "</body>"))
    dom = chromium("--dump-dom", checked.as_uri())
    assert dom.returncode == 0, dom.stderr[-2000:]
    got = json.loads(re.search(r'<pre id="vista-check">(.*?)</pre>', dom.stdout).group(1).replace("&quot;", '"'))
    assert got["images"] == 3 and got["loaded"] == 3, got  # two error-over-progress figures, the re-scoring histograms


def test_a_rerun_reuses_every_stage(experiment):
    root, args, s, first_s = experiment
    t0 = time.perf_counter()
    p = vista(*args, cwd=root)
    again_s = time.perf_counter() - t0
    assert p.returncode == 0, p.stderr[-3000:]
    s2 = json.loads(p.stdout.strip().splitlines()[-1])
    assert s2["result"] == s["result"] and s2["subsets"] == s["subsets"]
    assert all(t["reused"] for t in s2["training"].values())
    assert again_s < first_s


def test_a_catalog_too_small_is_one_line(experiment):
    root, _, _, _ = experiment
    p = vista("experiment", "score-controlled", "catalog", "--out", "exp2", "--n", "50", cwd=root)
    assert p.returncode == 2 and "14 scored episodes on rm75; the experiment needs 2 x --n (50) + --rollouts (20) = 120" in p.stderr
    assert "Traceback" not in p.stderr and not (root / "exp2").exists()
