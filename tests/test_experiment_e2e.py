"""`vista experiment score-controlled` end to end on a small strained corpus: synthesised (UMI
zarr with its ground truth), scored on rm75 and acone, then the experiment through its CLI (a
Prefect flow on the test session's server, its stages fanned out on a local Ray): two replicates,
so six exports (low and high once, the random subsets drawn afresh per replicate), eight training
runs and eight rollout sets; the report in headless Chromium, and a re-run that re-uses every
stage."""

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
            "--batch-size", "8", "--rollout-s", "1", "--other-robots", "acone", "--replicates", "2", "--json")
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
        for m in row.values():  # over the 2 training runs, each the mean of its 3 rollouts
            assert m["n"] == 2 and len(m["values"]) == 2 and m["lo"] <= m["mean"] <= m["hi"]
        curves = s["result"]["curves"][name]
        assert len(curves["pos_curve_mm"]["mean"]) == 20 and len(curves["rot_curve_deg"]["q75"]) == 20
    held = set(s["heldout"])
    assert len(held) == 3
    for name, sub in s["subsets"].items():
        assert len(sub["episodes"]) == 2  # one training set per replicate
        for eps, kinds in zip(sub["episodes"], sub["truth_replicates"]):
            assert len(eps) == 4 and not held & set(eps)
            assert kinds == _kinds(truth, eps)  # every training episode's ground truth found
    for name in ("low", "high"):  # the extremes train on the same episodes in both replicates, from one export
        assert s["subsets"][name]["episodes"][0] == s["subsets"][name]["episodes"][1]
        assert {t["dataset"] for t in s["training"][name]} == {str(root / "exp" / "data" / name)}
    for name in ("random_a", "random_b"):  # the random subsets are drawn afresh
        assert [t["dataset"] for t in s["training"][name]] == [str(root / "exp" / "data" / f"{name}.{r}") for r in (0, 1)]
    assert s["subsets"]["random_a"]["episodes"][0] != s["subsets"]["random_a"]["episodes"][1]
    assert max(s["subsets"]["low"]["S"][0]) <= min(s["subsets"]["high"]["S"][0])
    assert s["subsets"]["high"]["truth"] == {"none": 4}  # the 4 highest S of this corpus are all unstrained
    assert set(s["verdict"].split(";")[0].split()[:3]) & {"high-S", "high"}  # the first line says which way
    assert "over 2 training runs per subset" in s["verdict"]
    assert set(s["result"]["differences"]) == {"low_minus_high", "random_a_minus_random_b"}
    # re-scored on acone: the catalog's own S for these episodes
    assert sorted(s["cross_embodiment"]["acone"]) == ["high", "low"]
    assert all(len(v) == 4 for v in s["cross_embodiment"]["acone"].values())
    # each policy trained the same steps; replicate r of every subset from the same initial weights
    assert {t["steps"] for ts in s["training"].values() for t in ts} == {20}
    assert {name: [t["seed"] for t in ts] for name, ts in s["training"].items()} == {k: [0, 7919] for k in s["training"]}
    assert s["runner"] == ("ray" if (os.cpu_count() or 1) > 1 else "local")  # the runs fan out where there are CPUs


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
    assert all(t["reused"] for ts in s2["training"].values() for t in ts)
    assert again_s < first_s


def test_a_catalog_too_small_is_one_line(experiment):
    root, _, _, _ = experiment
    p = vista("experiment", "score-controlled", "catalog", "--out", "exp2", "--n", "50", cwd=root)
    assert p.returncode == 2 and "14 scored episodes on rm75; the experiment needs 2 x --n (50) + --rollouts (20) = 120" in p.stderr
    assert "Traceback" not in p.stderr and not (root / "exp2").exists()


def test_dual_arm_demonstrations_are_one_line(tmp_path):
    from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

    for k in range(4):
        write_episodes([synth_episode(700 + k, SynthConfig(image_size=16, n_waypoints=1))], "fastumi_hdf5", tmp_path / "raw",
                       f"episode_{k}", fps=30.0)
    score_into_catalog(tmp_path / "raw", tmp_path / "catalog", ("rm75",))
    p = vista("experiment", "score-controlled", "catalog", "--out", "exp", "--n", "1", "--rollouts", "2", cwd=tmp_path)
    assert p.returncode == 2 and "the experiment runs single-arm demonstrations, this one has 2 arms" in p.stderr, p.stderr[-2000:]
    assert "Traceback" not in p.stderr
