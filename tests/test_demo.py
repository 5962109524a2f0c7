"""The README's main job: `vista demo` on the embedded defaults (Prefect ephemeral API, local Ray),
and its catalog against the one the previous ingest path wrote (tests/data/demo_catalog_d1e8cdb.json:
`vista demo` at commit d1e8cdb, before the one-read ingest path and the replay speed-ups)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from vista_core.catalog.store import Catalog

pytestmark = pytest.mark.slow
REFERENCE = Path(__file__).parent / "data" / "demo_catalog_d1e8cdb.json"
# The 60 score rows as `vista demo` gives them today (written after the CLI split, the pydantic
# settings and the grouped flow parameters, before any change of behaviour after them): on a CPU
# with the same vector units as the pin's (its "cpu"), a refactor keeps every row to 1e-9 (two runs
# on one machine agree exactly). Another CPU's libm and numpy take other vector paths (FMA,
# AVX-512) and round differently: a FastUMI episode's content hash moves (its float64 sin/cos) and
# that row is held to the older reference's tolerances only; every other row to CROSS_CPU_TOL
# (measured between the first pin's host and an AVX2+FMA AMD EPYC: S 2.4e-10 points, tracking 4.0e-8 m, on the
# replay that is out of reach on r1pro; 1.2e-12 or less on the rest).
PINNED = Path(__file__).parent / "data" / "demo_scores_pinned.json"
CROSS_CPU_TOL = 1e-6  # points, m and deg alike

PINNED_COLUMNS = ("S", "S_home", "s_tc", "s_sr", "s_ef", "min_collision_dist_m", "max_track_pos_err_m", "max_track_rot_err_deg")
# The replay's arithmetic changed order (mink's frame-task residual computed over the QP's joints:
# equal to mink's to 1e-12), which 8 IK iterations a tick and 500 Hz physics carry into the last
# digits; measured: S within 2.8e-5 points, tracking errors within 9e-8 m and 2e-6 deg. Everything
# the speed-ups skip is exact (pair skipping: 0.0 difference in benchmarks/replay_throughput.py).
# The compiled tick loop (vista_core/replay/native) sums in yet another order: on 59 of the 60
# replays it matches the reference within 4.8e-5 points and 1.8e-7 m; on the one whose right arm is
# out of reach on r1pro (the IK creeping at its limits, 8 iterations every tick, the QPs' active
# sets decided by the last digits) measured S within 8.9e-4 points and the tracking error within
# 1.7e-6 m and 8.1e-3 deg of the reference (the Python loop today: 3.4e-5, 6.4e-8 m, 2.5e-6 deg).
S_TOL, POS_TOL_M, ROT_TOL_DEG = 5e-3, 1e-5, 0.05


def cpu_fingerprint() -> str:
    """The vector units that decide float64 rounding in libm and numpy (Linux's /proc/cpuinfo)."""
    import platform

    try:
        text = Path("/proc/cpuinfo").read_text()
        flags = set(text.split("flags", 1)[1].split("\n", 1)[0].split())
    except (OSError, IndexError):
        flags = set()
    units = {"avx", "avx2", "fma", "avx512f", "avx512dq", "avx512vl", "avx512bw"}
    return platform.machine() + ":" + ",".join(sorted(flags & units))


def test_demo_runs_the_ingest_flow_and_matches_the_previous_path(tmp_path):
    vista = str(Path(sys.executable).parent / "vista")
    proc = subprocess.run([vista, "demo", "--out", tmp_path], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert "pre-check: 30 episodes, 10 failed" in out and "replays this run: 60" in out
    cat = Catalog(tmp_path / "catalog")
    assert cat.read("episodes").num_rows == 30 and cat.read("scores").num_rows == 60
    report = out.split("report: ")[1].strip()
    assert Path(report).is_file()
    assert Path(report).read_text().count('alt="replay of ') == 9  # the demo keeps diagnostics: 3 worst per robot, plotted

    ref = json.loads(REFERENCE.read_text())
    episodes = {r["episode_id"]: r for r in cat.read("episodes").to_pylist()}
    assert set(episodes) == set(ref["episodes"])
    # The same generated episodes: equal content hashes, except where this machine's float64 sin/cos
    # round differently from the reference machine's. NumPy takes AVX-512 (SVML) paths for them on
    # CPUs that have it and libm elsewhere, last-bit apart; the FastUMI HDF5 files store float64, so
    # their hashes move with the CPU (seen on an AMD EPYC without AVX-512), while every other format
    # still matches. Their scores are held to the same tolerances below either way.
    moved = {eid for eid, want in ref["episodes"].items() if episodes[eid]["content_hash"] != want["content_hash"]}
    assert all(eid.startswith("fastumi_hdf5") for eid in moved), sorted(moved)
    for eid, want in ref["episodes"].items():
        got = episodes[eid]
        assert (got["precheck_passed"], got["reasons"]) == (want["precheck_passed"], want["reasons"]), eid
        assert [d.replace(str(tmp_path), "<out>") for d in got["details"] or []] == want["details"], eid
    scores = {f'{r["episode_id"]}|{r["embodiment"]}': r for r in cat.read("scores").to_pylist()}
    assert set(scores) == set(ref["scores"])
    for key, want in ref["scores"].items():
        got = scores[key]
        assert got["content_hash"] == want["content_hash"] or key.split("|")[0] in moved, key
        # the diagnosis' kind; its figures come from a quasi-static re-solve that ends in another local
        # optimum from a start that differs in the last digits (an out-of-reach 168 vs 208 mm seen)
        assert (got["cause"] or "").split(":")[0] == (want["cause"] or "").split(":")[0], key
        for col in ("S", "S_home", "s_tc", "s_sr", "s_ef"):
            assert got[col] == pytest.approx(want[col], abs=S_TOL), (key, col)
        # no replay in s_tc: equal up to the last bits of the floating point
        assert got["s_tc"] == pytest.approx(want["s_tc"], abs=1e-9) and got["max_step_pos_m"] == pytest.approx(want["max_step_pos_m"], abs=1e-12)
        assert got["min_collision_dist_m"] == pytest.approx(want["min_collision_dist_m"], abs=POS_TOL_M), key  # measured 5e-13
        assert got["max_track_pos_err_m"] == pytest.approx(want["max_track_pos_err_m"], abs=POS_TOL_M), key
        assert got["max_track_rot_err_deg"] == pytest.approx(want["max_track_rot_err_deg"], abs=ROT_TOL_DEG), key

    # self-collision describes the demonstration: at every replay's closest tick with s_sr < 50, no
    # posture with the TCPs held (within the velocity budget from the tick before) keeps the pair
    # more than 5 mm further apart than the replay did (issue 34; rm75's folded elbows are forced)
    low = [r for r in scores.values() if r["s_sr"] is not None and r["s_sr"] < 50]
    assert low and all(r["best_clearance_m"] is not None for r in low)
    for r in low:
        assert r["min_collision_dist_m"] >= r["best_clearance_m"] - 0.005, (r["episode_id"], r["embodiment"], r["cause"])
        assert "posture forced" in r["cause"] or "reachable" in r["cause"], r["cause"]
    assert all(r["best_clearance_m"] is None for r in scores.values() if r["s_sr"] is not None and r["s_sr"] >= 50)

    pin = json.loads(PINNED.read_text())
    pinned, same_cpu = pin["scores"], pin["cpu"] == cpu_fingerprint()
    tol = 1e-9 if same_cpu else CROSS_CPU_TOL
    assert set(pinned) == set(scores) and len(pinned) == 60
    for key, want in pinned.items():
        got = scores[key]
        assert (got["replay_hash"], got["score_version"]) == (want["replay_hash"], want["score_version"]), key
        if got["content_hash"] != want["content_hash"]:  # another CPU's float64 sin/cos (FastUMI HDF5 only)
            assert not same_cpu and key.startswith("fastumi_hdf5"), key
            continue
        for col in PINNED_COLUMNS:
            assert (got[col] is None) == (want[col] is None), (key, col)
            if want[col] is not None:
                assert abs(got[col] - want[col]) <= tol, (key, col, got[col], want[col], pin["cpu"], cpu_fingerprint())

    # The old path's structure on today's replay code: every robot reads each episode again and
    # computes continuity itself (the ingest now reads once, computes continuity once and batches
    # episodes into tasks). The same settings give the same catalog, to 1e-9.
    import time

    import robots
    from vista_core.formats import read_source
    from vista_core.precheck import precheck
    from vista_core.replay.engine import ReplayParams
    from vista_core.replay.verdict import verdict

    start, compared = time.perf_counter(), 0
    for name in ("rm75", "acone", "r1pro"):
        emb = robots.load(name)
        for item in read_source(tmp_path / "episodes"):
            if not precheck(item).passed:
                assert not episodes[item.episode_id]["precheck_passed"]
                continue
            got = scores[f"{item.episode_id}|{name}"]
            res = verdict(item, emb, ReplayParams(keep_diagnostics=True)).score
            for col, want in (("S", res.S), ("s_tc", res.s_tc), ("s_sr", res.s_sr), ("s_ef", res.s_ef),
                              ("min_collision_dist_m", res.raw.min_collision_dist_m),
                              ("max_track_pos_err_m", res.raw.max_track_pos_err_m)):
                assert abs(got[col] - want) <= 1e-9, (item.episode_id, name, col, got[col], want)
            compared += 1
    assert compared == 60
    print(f"old-path structure: {compared} replays equal to 1e-9 in {time.perf_counter() - start:.0f} s")
