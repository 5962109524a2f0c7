"""ingest_and_validate and rescore as real Prefect flows on a local Ray (slow: they start both)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from vista_core.catalog.query import query
from vista_core.catalog.store import Catalog
from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

pytestmark = pytest.mark.slow
VISTA = str(Path(sys.executable).parent / "vista")


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    root = tmp_path_factory.mktemp("raw")
    cfg = SynthConfig(image_size=16, n_waypoints=1)
    for k in range(3):
        write_episodes([synth_episode(200 + k, cfg)], "fastumi_hdf5", root, f"episode_{k}", fps=30.0)
    from vista_core.synth.generate import inject

    bad = inject(synth_episode(299, cfg), "time_gap", "fastumi_hdf5")
    write_episodes([bad], "fastumi_hdf5", root, "episode_bad", fps=30.0)
    (root / "episode_9.hdf5").write_bytes(b"\x00garbage" * 100)
    return root


def ingest(raw, catalog, ray_address, *extra):
    """One ``vista ingest`` on the session's Ray cluster (``ray_cluster``)."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "PREFECT_LOGGING_LEVEL"}  # the CLI's own defaults, as a user gets them
    proc = subprocess.run([VISTA, "ingest", raw, "--catalog", catalog, "--embodiment", "rm75,acone", "--batch-size", "2",
                           "--ray-address", ray_address, "--json", *map(str, extra)], capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # a normal run is quiet: no Prefect/Ray INFO banners, no telemetry ERROR, no traceback
    noise = [line for line in proc.stderr.splitlines() if any(w in line for w in (" INFO ", "| INFO", "ERROR", "Traceback"))]
    assert not noise, noise[:5]
    return json.loads(proc.stdout[proc.stdout.index("{"):])


def test_ingest_is_incremental_and_rescore_needs_no_replay(raw, tmp_path, ray_cluster):
    cat_dir = tmp_path / "catalog"
    first = ingest(raw, cat_dir, ray_cluster)
    assert first["listed"] == 5 and first["precheck_failed"] == 2 and first["replays"] == 6
    assert first["precheck_failed_by_reason"]["unreadable_file"] == 1 and "pose_gap" in first["precheck_failed_by_reason"]
    cat = Catalog(cat_dir)
    eps = {r["episode_id"]: r for r in cat.read("episodes").to_pylist()}
    assert len(eps) == 5
    assert eps["episode_bad.hdf5"]["reasons"] == ["pose_gap"] and eps["episode_9.hdf5"]["reasons"] == ["unreadable_file"]
    scores = cat.read("scores").to_pylist()
    assert {(r["episode_id"], r["embodiment"]) for r in scores} == {(f"episode_{k}.hdf5", e) for k in range(3) for e in ("rm75", "acone")}

    again = ingest(raw, cat_dir, ray_cluster)  # same data, same parameters: nothing to do
    assert again["replays"] == 0 and again["episode_rows_written"] == 0 and again["skipped_already_scored"] == 6
    assert Path(first["report"]).is_file() and "Score distributions" in Path(again["report"]).read_text()
    assert len(cat.parts("scores")) == len(list((cat_dir / "scores").glob("part-*.parquet")))
    assert cat.read("scores").num_rows == 6

    proc = subprocess.run([VISTA, "rescore", cat_dir, "--weights", "0.5,2,0.5", "--json"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(proc.stdout[proc.stdout.index("{"):])
    assert res["rescored"] == 6 and res["replays"] == 0
    # the re-scored S equals a full re-score (replay) with the new weights into a fresh catalog
    full = ingest(raw, tmp_path / "full", ray_cluster, "--weights", "0.5,2,0.5")
    assert full["replays"] == 6
    new = {(r["content_hash"], r["embodiment"]): r["S"] for r in
           query(cat, f"SELECT * FROM scores WHERE score_version = '{res['score_version']}'").to_pylist()}
    ref = {(r["content_hash"], r["embodiment"]): r["S"] for r in Catalog(tmp_path / "full").read("scores").to_pylist()}
    assert new.keys() == ref.keys()
    for k in ref:
        assert abs(new[k] - ref[k]) <= 1e-9
    old = query(cat, f"SELECT count(*) AS n FROM scores WHERE score_version <> '{res['score_version']}'").to_pylist()[0]["n"]
    assert old == 6  # the earlier score version is kept


def test_a_few_episodes_run_in_the_flows_own_process_with_the_same_scores(raw, tmp_path, ray_cluster):
    """The default runner (auto) does not start Ray for 5 episodes (a local Ray costs ~15 s here),
    and the catalog it writes equals the one a run on Ray writes."""
    import os
    import shutil
    import tempfile

    def run(catalog, *extra):
        ray_tmp = Path(tempfile.mkdtemp(prefix="vr-"))  # short: Ray's socket paths have a length limit
        env = {**{k: v for k, v in os.environ.items() if k != "PREFECT_LOGGING_LEVEL"}, "RAY_TMPDIR": str(ray_tmp)}
        try:
            proc = subprocess.run([VISTA, "ingest", raw, "--catalog", catalog, "--embodiment", "rm75,acone", "--json", *extra],
                                  capture_output=True, text=True, timeout=900, env=env)
            assert proc.returncode == 0, proc.stderr[-3000:]
            return json.loads(proc.stdout[proc.stdout.index("{"):]), any(ray_tmp.rglob("session_*"))
        finally:
            shutil.rmtree(ray_tmp, ignore_errors=True)

    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    local, ray_started = run(tmp_path / "local")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert local["runner"] == "local" and not ray_started
    assert local["listed"] == 5 and local["replays"] == 6 and local["nodes_used"] == 1
    # the tasks' own CPU on the work: within what the whole `vista` process spent (imports, Prefect too)
    spent = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    assert 0.0 < local["work_cpu_s"] < spent, (local["work_cpu_s"], spent)
    on_ray, ray_started = run(tmp_path / "ray", "--runner", "ray", "--ray-address", ray_cluster)
    assert on_ray["runner"] == "ray" and not ray_started and on_ray["replays"] == 6 and on_ray["work_cpu_s"] > 0.0
    assert on_ray["nodes_used"] == 2  # the session's two-node cluster, no local Ray of its own

    def rows(cat, table, key):
        return {key(r): r for r in Catalog(cat).read(table).to_pylist()}

    cols = ("s_tc", "s_sr", "s_ef", "S", "min_collision_dist_m", "max_track_pos_err_m", "cause")
    a = rows(tmp_path / "local", "scores", lambda r: (r["episode_id"], r["embodiment"]))
    b = rows(tmp_path / "ray", "scores", lambda r: (r["episode_id"], r["embodiment"]))
    assert a.keys() == b.keys() and len(a) == 6
    assert all({c: a[k][c] for c in cols} == {c: b[k][c] for c in cols} for k in a)
    ea = rows(tmp_path / "local", "episodes", lambda r: r["episode_id"])
    eb = rows(tmp_path / "ray", "episodes", lambda r: r["episode_id"])
    assert {k: (r["content_hash"], r["reasons"]) for k, r in ea.items()} == {k: (r["content_hash"], r["reasons"]) for k, r in eb.items()}
