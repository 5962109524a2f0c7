"""Hostile and careless input: each case gets its specific reason (or a one-line refusal, exit 2),
and nothing good is lost. The ingest/export end of these cases is in test_hostile_e2e.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from vista_core.catalog.query import QueryRefused, query, summary
from vista_core.catalog.store import Catalog, CatalogError, CatalogLocked
from vista_core.formats import ReadOptions, read_source
from vista_core.precheck import precheck
from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

VISTA = str(Path(sys.executable).parent / "vista")
CFG = SynthConfig(image_size=16, n_waypoints=1, fps=30.0)


def run(*args, **kw):
    return subprocess.run([VISTA, *map(str, args)], capture_output=True, text=True, timeout=600, **kw)


def one_line_usage_error(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-500:], proc.stderr[-2000:])
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in proc.stderr, proc.stderr


def strict_json(text: str):
    """json.loads that refuses NaN/Infinity (what other languages' parsers do)."""
    def bad(x):
        raise ValueError(f"non-standard JSON constant {x}")
    return json.loads(text, parse_constant=bad)


# ------------------------------------------------------------------------------- readers


def test_empty_or_header_only_clamp_file_is_missing_stream(tmp_path):
    ep = synth_episode(1, CFG)
    for k, content in enumerate(("", "# timestamp width_mm\n")):
        path = write_episodes([ep], "fastumi_session", tmp_path, f"s{k}", fps=30)
        (path / "right_hand/Clamp_Data/clamp_data_tum.txt").write_text(content)
        (fail,) = read_source(path)
        r = precheck(fail)
        assert r.reasons == ["missing_stream"] and "no gripper samples" in r.details[0]
        assert ("empty file" if not content else "header only") in r.details[0]


def test_hdf5_declaring_ten_million_samples_is_refused_cheaply(tmp_path):
    """66 KB on disk, 10 million samples declared: refused before anything is allocated."""
    import h5py

    p = tmp_path / "episode_0.hdf5"
    with h5py.File(p, "w") as f:
        f.create_dataset("observations/qpos", shape=(10_000_000, 8), dtype="f8", chunks=(1024, 8))
        f["observations/qpos"][:10] = 1.0
        f.create_dataset("observations/images/front", shape=(10_000_000, 64, 64, 3), dtype="u1", chunks=(1, 64, 64, 3))
    assert p.stat().st_size < 200_000
    tracemalloc.start()
    (fail,) = read_source(p)
    r = precheck(fail)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert r.reasons == ["unreadable_file"] and "10000000" in r.details[0]
    assert peak < 300e6, f"peak {peak / 1e6:.0f} MB"
    # declared within the limit but not stored: refused by the stored-chunk check, same budget
    q = tmp_path / "episode_1.hdf5"
    with h5py.File(q, "w") as f:
        f.create_dataset("observations/qpos", shape=(900_000, 8), dtype="f8", chunks=(1024, 8))
        f["observations/qpos"][:10] = 1.0
    tracemalloc.start()
    (fail,) = read_source(q)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert fail.code == "unreadable_file" and "stores 1 of its 879 chunks" in fail.detail and peak < 300e6


@pytest.mark.filterwarnings("ignore:Duplicate name")  # this test rewrites an entry of the zip in place
def test_zarr_with_decreasing_episode_ends_is_unreadable(tmp_path):
    import zarr

    path = write_episodes([synth_episode(k, CFG) for k in range(3)], "umi_zarr", tmp_path, "d", fps=30)
    store = zarr.ZipStore(str(path), mode="a")
    zarr.open_group(store)["meta/episode_ends"][:] = np.array([300, 153, 347])
    store.close()
    items = list(read_source(path))
    assert len(items) == 1 and items[0].code == "unreadable_file"
    assert "[300, 153, 347]" in items[0].detail and "ReplayBuffer" in items[0].detail


@pytest.mark.filterwarnings("ignore:Duplicate name")  # these tests rewrite an entry of the zip in place
@pytest.mark.parametrize("ends, reason", [
    (lambda n: [n // 4, n // 2], "belong to no episode"),   # a short index: the tail would vanish without a word
    (lambda n: [n / 2 + 0.5, float(n)], "dtype float64"),    # a float index is no ReplayBuffer's
    (lambda n: [n // 2, n + 7], "past the data"),
    (lambda n: [], "declares no episode"),                    # was "division by zero"
])
def test_hostile_zarr_episode_ends_that_do_not_cover_the_data_are_refused(tmp_path, ends, reason):
    import zarr

    path = write_episodes([synth_episode(k, CFG) for k in range(3)], "umi_zarr", tmp_path, "d", fps=30)
    mem = zarr.MemoryStore()
    with zarr.ZipStore(str(path), mode="r") as src:
        zarr.copy_store(src, mem)
    root = zarr.open_group(mem)
    ends = ends(root["data/robot0_eef_pos"].shape[0])
    del root["meta/episode_ends"]
    dtype = np.float64 if any(isinstance(e, float) for e in ends) else np.int64
    root.create_dataset("meta/episode_ends", data=np.asarray(ends, dtype=dtype), chunks=(max(1, len(ends)),))
    path.unlink()
    with zarr.ZipStore(str(path), mode="w") as dst:
        zarr.copy_store(mem, dst)
    items = list(read_source(path))
    assert len(items) == 1 and items[0].code == "unreadable_file", items
    assert reason in items[0].detail, items[0].detail
    assert precheck(items[0]).reasons == ["unreadable_file"]


def test_hostile_slam_csv_with_a_byte_order_mark_is_read(tmp_path):
    ep = synth_episode(2, SynthConfig(image_size=16, n_waypoints=1, fps=30.0, arms=("right",)))
    plain = write_episodes([ep], "slam_csv", tmp_path / "plain", "s", fps=30)
    bom = write_episodes([ep], "slam_csv", tmp_path / "bom", "s", fps=30)
    csvs = [bom] if bom.suffix == ".csv" else sorted(bom.rglob("*.csv"))
    for c in csvs:
        c.write_bytes(b"\xef\xbb\xbf" + c.read_bytes())
    (a,), (b,) = list(read_source(plain)), list(read_source(bom))
    assert getattr(b, "code", None) is None, b
    assert len(csvs) >= 1
    np.testing.assert_array_equal(a.arms["right"].position, b.arms["right"].position)


def test_hostile_hdf5_external_link_out_of_the_source_is_refused(tmp_path):
    import h5py

    path = write_episodes([synth_episode(3, CFG)], "fastumi_hdf5", tmp_path / "src", "ep", fps=30)
    outside = tmp_path / "elsewhere" / "secret.hdf5"
    outside.parent.mkdir()
    with h5py.File(path, "a") as f:
        name = next(n for n in _datasets(f) if f[n].ndim >= 1 and f[n].shape[0] > 1)
        with h5py.File(outside, "w") as g:
            g[name] = f[name][:]
        del f[name]
        f[name] = h5py.ExternalLink(str(outside), name)
    (item,) = list(read_source(path))
    assert item.code == "unreadable_file" and "external link" in item.detail and "secret.hdf5" in item.detail, item


def _datasets(f) -> list[str]:
    import h5py

    out: list[str] = []
    f.visititems(lambda n, o: out.append(n) if isinstance(o, h5py.Dataset) else None)
    return out


def test_hostile_special_files_named_like_episodes_are_reported_not_skipped(tmp_path):
    src = tmp_path / "src"
    good = write_episodes([synth_episode(4, CFG)], "fastumi_hdf5", src, "good", fps=30)
    os.mkfifo(src / "fifo.hdf5")
    (src / "dev.hdf5").symlink_to("/dev/zero")
    (src / "loop.hdf5").symlink_to(src / "loop.hdf5")
    (src / "dangling.hdf5").symlink_to(src / "gone.hdf5")
    items = {Path(getattr(i, "source", "")).name or i.episode_id: i for i in read_source(src)}
    assert items[good.name].__class__.__name__ == "Episode"
    expect = {"fifo.hdf5": "a FIFO", "dev.hdf5": "a character device", "loop.hdf5": "a symlink loop",
              "dangling.hdf5": "a dangling symlink"}
    for name, what in expect.items():
        item = next(i for i in read_source(src) if i.episode_id == name)
        assert item.code == "unreadable_file" and what in item.detail, (name, item)
    from vista_core.formats.refs import list_refs

    assert len(list_refs(src)) == 5  # listing never opens the FIFO (it would block)


@pytest.mark.parametrize("fps", [0, -30, "abc", None, float("nan"), "30", True, 1e-300, 1e300])
def test_hostile_lerobot_fps_that_is_no_frame_rate_is_refused(tmp_path, fps):
    """A string ("30") or a boolean is not read as a number, and 1e-300 / 1e300 Hz are no recording's rate."""
    path = write_episodes([synth_episode(1, CFG)], "lerobot_v21", tmp_path, "ds", fps=30)
    info = json.loads((path / "meta/info.json").read_text())
    info["fps"] = fps
    (path / "meta/info.json").write_text(json.dumps(info))
    (fail,) = read_source(path)
    assert fail.code == "unreadable_file" and "fps" in fail.detail


def test_read_options_refuse_bad_numbers():
    for bad in (0, -1, float("nan"), float("inf"), 1e-300, 1e300, True):
        with pytest.raises(ValueError, match="fps must be"):
            ReadOptions(fps=bad)
    assert ReadOptions(fps=30).fps == 30 and ReadOptions(fps=0.5).fps == 0.5


def test_every_other_quaternion_negated_gives_the_same_scores(tmp_path):
    """q and -q are one rotation: continuity, the pre-check's angular speed, alignment (SLERP) and
    the replay give the same numbers when every other sample's sign is flipped."""
    import robots
    from vista_core.replay.engine import score_episode

    ep = synth_episode(4, SynthConfig(image_size=16, n_waypoints=1, fps=30.0, arms=("right",)))
    flipped = synth_episode(4, SynthConfig(image_size=16, n_waypoints=1, fps=30.0, arms=("right",)))
    q = flipped.arms["right"].quat_xyzw.copy()
    q[1::2] *= -1
    flipped.arms["right"].quat_xyzw = q
    assert precheck(ep).passed and precheck(flipped).passed
    emb = robots.load("rm75")
    a, b = score_episode(ep, emb), score_episode(flipped, emb)
    for k in ("s_tc", "s_sr", "s_ef", "S"):
        assert getattr(a, k) == pytest.approx(getattr(b, k), abs=1e-9), k
    assert a.raw.max_track_rot_err_deg == pytest.approx(b.raw.max_track_rot_err_deg, abs=1e-9)
    # the export writes them sign-continuous
    from vista_core.catalog.export import uniform_episode

    u = uniform_episode(flipped, 30).arms["right"].quat_xyzw
    assert np.all(np.sum(u[1:] * u[:-1], axis=1) > 0)


# ------------------------------------------------------------------------------- CLI


def test_explicit_input_nothing_reads_is_exit_2(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    one_line_usage_error(run("precheck", tmp_path / "notes.txt"), "no supported episode format", "--format")
    one_line_usage_error(run("precheck", tmp_path), "no supported episode format", "slam_csv")
    one_line_usage_error(run("score", tmp_path, "--embodiment", "rm75"), "no supported episode format")
    one_line_usage_error(run("ingest", tmp_path, "--catalog", tmp_path / "cat"), "no supported episode format")
    assert not (tmp_path / "cat").exists()  # refused before anything started


def test_numbers_that_are_not_numbers_are_usage_errors(tmp_path):
    src = tmp_path / "raw"
    assert run("synth", src, "--episodes", "1", "--size", "16", "--waypoints", "1").returncode == 0
    one_line_usage_error(run("score", src, "--embodiment", "rm75", "--control-hz", "0"), "--control-hz")
    one_line_usage_error(run("score", src, "--embodiment", "rm75", "--control-hz", "nan"), "not a finite number")
    one_line_usage_error(run("score", src, "--embodiment", "rm75", "--weights", "nan,1,1"), "--weights")
    one_line_usage_error(run("score", src, "--embodiment", "rm75", "--weights", "1,1"), "three numbers")
    one_line_usage_error(run("precheck", src, "--fps", "-5"), "--fps")
    one_line_usage_error(run("precheck", src, "--state-layout", "euler9"), "unknown --state-layout")
    one_line_usage_error(run("export", tmp_path / "nocat", "--out", tmp_path / "o"), "no catalog")
    Catalog(tmp_path / "cat")
    one_line_usage_error(run("rescore", tmp_path / "cat", "--weights", "nan,1,1"), "--weights", "finite")
    one_line_usage_error(run("export", tmp_path / "cat", "--out", tmp_path / "o", "--threshold", "inf"), "--threshold")
    assert not list((tmp_path / "cat").glob("scores/*"))  # nothing written
    one_line_usage_error(run("scoer", src), "invalid choice")


@pytest.fixture(scope="module")
def scored_catalog(tmp_path_factory):
    """One synthetic episode scored on rm75 (no Prefect, no Ray), shared by the tests below."""
    from conftest import score_into_catalog

    root = tmp_path_factory.mktemp("scored")
    src = write_episodes([synth_episode(7, CFG)], "fastumi_hdf5", root / "raw", "ep", fps=30)
    cat, _ = score_into_catalog(src, root / "cat", ["rm75"])
    return cat


def test_hostile_export_usage_errors_are_one_line_with_what_is_valid(scored_catalog, tmp_path):
    cat = scored_catalog.root
    one_line_usage_error(run("export", cat, "--out", tmp_path / "o1", "--policy", "finetune"), "needs --embodiment")
    one_line_usage_error(run("export", cat, "--out", tmp_path / "o2", "--policy", "finetune", "--embodiment", "rm57"),
                         "'rm57'", "scored: rm75")
    one_line_usage_error(run("export", cat, "--out", tmp_path / "o3", "--score-version", "deadbeef"), "'deadbeef'", "versions:")
    assert not any((tmp_path / f"o{k}").exists() for k in (1, 2, 3))


def _immutable(path: Path, on: bool) -> bool:
    """chattr +i / -i on every file and folder under ``path`` (root ignores permission bits, not this)."""
    flag = "+i" if on else "-i"
    return subprocess.run(["chattr", "-R", flag, str(path)], capture_output=True).returncode == 0


def test_hostile_read_only_catalog_is_one_line_before_any_work(scored_catalog, tmp_path):
    import shutil

    cat = tmp_path / "ro"
    shutil.copytree(scored_catalog.root, cat)
    src = tmp_path / "raw"
    write_episodes([synth_episode(8, CFG)], "fastumi_hdf5", src, "ep", fps=30)
    if os.geteuid() == 0:
        if not _immutable(cat, True):
            pytest.skip("chattr +i is not supported on this file system")
    else:
        for p in [cat, *cat.rglob("*")]:
            p.chmod(0o555 if p.is_dir() else 0o444)
    before = sorted(p.relative_to(cat).as_posix() for p in cat.rglob("*"))
    try:
        for args in (("ingest", src, "--catalog", cat, "--embodiment", "rm75", "--runner", "local"),
                     ("rescore", cat, "--weights", "1,1,1"),
                     ("export", cat, "--out", tmp_path / "out", "--threshold", "0")):
            proc = run(*args)
            one_line_usage_error(proc, "is not writable")
            assert "ERROR" not in proc.stdout + proc.stderr
        assert not (tmp_path / "out").exists()  # export wrote no dataset
    finally:
        if os.geteuid() == 0:
            _immutable(cat, False)
    assert sorted(p.relative_to(cat).as_posix() for p in cat.rglob("*")) == before  # nothing half-written


def test_hostile_full_catalog_disk_is_one_line_before_any_work(scored_catalog, tmp_path):
    """A catalog on a disk with 4 MiB free (a tmpfs as root): refused before anything is written."""
    import shutil

    cat = tmp_path / "full"
    cat.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(cat)],
                                           capture_output=True).returncode != 0:
        pytest.skip("needs root and tmpfs to make a small disk")
    try:
        shutil.copytree(scored_catalog.root, cat, dirs_exist_ok=True)
        before = sorted(p.relative_to(cat).as_posix() for p in cat.rglob("*"))
        src = tmp_path / "raw"
        write_episodes([synth_episode(9, CFG)], "fastumi_hdf5", src, "ep", fps=30)
        for args in (("ingest", src, "--catalog", cat, "--embodiment", "rm75", "--runner", "local"),
                     ("rescore", cat, "--weights", "1,1,1")):
            one_line_usage_error(run(*args), "MiB free")
        assert sorted(p.relative_to(cat).as_posix() for p in cat.rglob("*")) == before
    finally:
        subprocess.run(["umount", str(cat)], capture_output=True)


def test_score_json_is_standard_json(tmp_path):
    src = tmp_path / "raw"
    assert run("synth", src, "--episodes", "1", "--size", "16", "--waypoints", "1").returncode == 0
    assert run("synth", src, "--episodes", "1", "--size", "16", "--waypoints", "1", "--fault", "time_gap",
               "--name", "gap").returncode == 0
    proc = run("score", src, "--embodiment", "rm75", "--json")
    assert proc.returncode == 0, proc.stderr
    rows = strict_json(proc.stdout)
    assert {r["episode_id"]: r["S"] is None for r in rows} == {"episode_0.hdf5": False, "gap_0.hdf5": True}
    assert all(r["S_cross"] is None for r in rows if r["episode_id"] == "gap_0.hdf5")
    pre = strict_json(run("precheck", src, "--json").stdout)
    assert len(pre) == 2


def test_control_characters_in_names_cannot_forge_lines(tmp_path):
    src = tmp_path / "raw"
    assert run("synth", src, "--episodes", "1", "--size", "16", "--waypoints", "1",
               "--name", "evil\nok   fake_episode.hdf5").returncode == 0
    proc = run("precheck", src)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert not any(line.startswith("ok   fake_episode") for line in lines)
    assert any("evil\\nok" in line for line in lines)


# ------------------------------------------------------------------------------- catalog


def _rows(n=2):
    from datetime import datetime, timezone

    t = datetime(2026, 1, 1, tzinfo=timezone.utc)
    return [{"episode_id": f"e{k}", "source": "/x", "format": "fastumi_hdf5", "content_hash": f"h{k}", "arms": ["right"],
             "n_samples": 100, "duration_s": 3.3, "precheck_passed": True, "reasons": [], "details": [], "notes": [],
             "read_options": None, "s_tc": 99.0, "max_step_pos_m": 0.001, "max_step_rot_deg": 0.1, "sample_hz": 30.0,
             "run_id": "r", "ingested_at": t} for k in range(n)]


def test_append_refuses_missing_unknown_keys_and_nan(tmp_path):
    cat = Catalog(tmp_path)
    rows = _rows()
    with pytest.raises(CatalogError, match="missing keys \\['sample_hz'\\]"):
        cat.append("episodes", [{k: v for k, v in rows[0].items() if k != "sample_hz"}], "r")
    with pytest.raises(CatalogError, match="unknown keys \\['S'\\]"):
        cat.append("episodes", [{**rows[0], "S": 1.0}], "r")
    with pytest.raises(CatalogError, match="non-finite"):
        cat.append("episodes", [{**rows[0], "s_tc": float("nan")}], "r")
    assert cat.parts("episodes") == []  # nothing half-written
    cat.append("episodes", rows, "r")
    assert cat.read("episodes").num_rows == 2


def test_query_reads_the_catalog_and_nothing_else(tmp_path):
    cat = Catalog(tmp_path / "cat")
    cat.append("episodes", _rows(), "r")
    assert query(cat, "SELECT count(*) AS n FROM episodes").to_pylist() == [{"n": 2}]
    assert query(cat, "EXPLAIN SELECT * FROM scores").num_rows >= 1
    forged = (tmp_path / "cat/scores/part-99990101T000000000000-forged00-00000000.parquet").as_posix()
    for sql in ("SELECT * FROM read_csv('/etc/passwd')",
                f"COPY (SELECT * FROM episodes) TO '{forged}'",
                "ATTACH '/tmp/other.duckdb' AS o",
                "INSTALL httpfs", "LOAD httpfs",
                "CREATE TABLE t AS SELECT 1",
                "SET enable_external_access = true",
                "SELECT 1; SELECT 2"):
        with pytest.raises(Exception) as info:
            query(cat, sql)
        assert isinstance(info.value, QueryRefused) or "disabled by configuration" in str(info.value), (sql, info.value)
    assert not Path(forged).exists() and len(cat.parts("scores")) == 0
    # through the CLI: one line, exit 2
    for sql in ("SELECT * FROM read_csv('/etc/passwd')", f"COPY (SELECT 1) TO '{forged}'", "ATTACH 'x.db'", "LOAD httpfs"):
        proc = run("catalog", "query", tmp_path / "cat", sql)
        one_line_usage_error(proc, "query refused")
        assert "root:" not in proc.stdout
    ok = run("catalog", "query", tmp_path / "cat", "SELECT episode_id FROM episodes ORDER BY 1")
    assert ok.returncode == 0 and ok.stdout.split() == ["episode_id", "e0", "e1"]


def test_hostile_catalog_query_is_bounded_in_time_memory_and_rows(tmp_path):
    """A billion-element list, an endless count, a recursive CTE and 30 million rows: each stops
    at its limit with a one-line reason; nothing reaches gigabytes."""
    import resource
    import time

    from vista_core.catalog.query import QueryLimits, QueryStopped, run_query

    cat = Catalog(tmp_path / "cat")
    cat.append("episodes", _rows(), "r")
    small = QueryLimits(timeout_s=3.0, memory_bytes=256 << 20, max_rows=1000)
    for sql, limit in (("SELECT len(list(range)) FROM range(1000000000)", "memory limit"),
                       ("SELECT count(*) FROM range(100000000000000)", "time limit"),
                       ("SELECT count(*) FROM range(200000) a, range(200000) b", "time limit"),
                       ("WITH RECURSIVE t(n) AS (SELECT 1 UNION ALL SELECT n + 1 FROM t) SELECT count(*) FROM t", "limit")):
        t0 = time.monotonic()
        with pytest.raises(QueryStopped, match=limit):
            run_query(cat, sql, small)
        assert time.monotonic() - t0 < 30, sql
    table, truncated = run_query(cat, "SELECT * FROM range(30000000)", small)
    assert truncated and table.num_rows == 1000
    with pytest.raises(QueryStopped, match="row limit"):
        query(cat, "SELECT * FROM range(30000000)", small)
    # the CLI: one line and exit 2 at a limit; a note on stderr when rows were left out
    proc = run("catalog", "query", tmp_path / "cat", "SELECT count(*) FROM range(100000000000000)", "--timeout", "2")
    one_line_usage_error(proc, "stopped after 2 s", "--timeout")
    proc = run("catalog", "query", tmp_path / "cat", "SELECT len(list(range)) FROM range(1000000000)", "--memory", "128")
    one_line_usage_error(proc, "memory limit", "--memory")
    proc = run("catalog", "query", tmp_path / "cat", "SELECT * FROM range(30000000)")
    assert proc.returncode == 0 and len(proc.stdout.splitlines()) == 1 + 10_000 and "--max-rows" in proc.stderr
    for bad in (("--timeout", "nan"), ("--memory", "1"), ("--max-rows", "0")):
        one_line_usage_error(run("catalog", "query", tmp_path / "cat", "SELECT 1", *bad), bad[0])
    assert resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss < 3 << 20  # KiB: every CLI run stayed under 3 GiB


def test_truncated_part_is_quarantined_and_the_rest_reads(tmp_path):
    cat = Catalog(tmp_path / "cat")
    good = cat.append("episodes", _rows(2), "r1")
    bad = cat.append("episodes", [{**_rows(3)[2]}], "r2")
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    cat2 = Catalog(tmp_path / "cat")
    assert cat2.read("episodes").num_rows == 2  # good rows untouched
    s = summary(cat2)
    assert [q["part"] for q in s["quarantined"]] == [bad.name] and "footer" in s["quarantined"][0]["reason"]
    assert good.exists() and not bad.exists() and (tmp_path / "cat/quarantine/episodes" / bad.name).exists()
    proc = run("catalog", "summary", tmp_path / "cat")
    assert proc.returncode == 0 and "quarantined parts: 1" in proc.stdout, proc.stderr
    # a part with foreign columns (a forged file) is quarantined too
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"episode_id": ["x"], "evil": [1]}), tmp_path / "cat/episodes/part-zzz.parquet")
    assert Catalog(tmp_path / "cat").read("episodes").num_rows == 2
    assert len(summary(Catalog(tmp_path / "cat"))["quarantined"]) == 2


def test_catalog_lock_serialises_and_detects_stale_locks(tmp_path):
    cat = Catalog(tmp_path)
    seen = []
    with cat.lock("run A"):
        with pytest.raises(CatalogLocked, match="run A"):
            with Catalog(tmp_path).lock("run B", wait_s=0.6, on_wait=seen.append):
                pass
    assert seen and seen[0]["owner"] == "run A"
    with Catalog(tmp_path).lock("run C"):  # released: free again
        pass
    # a lock left by a dead process is stale and taken over
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / ".lock").write_text(json.dumps({"owner": "crashed", "pid": dead.pid, "host": os.uname().nodename,
                                                "since": "2026-01-01", "token": "x"}))
    with Catalog(tmp_path).lock("run D", wait_s=0):
        assert json.loads((tmp_path / ".lock").read_text())["owner"] == "run D"
    assert not (tmp_path / ".lock").exists()


def test_atomic_writes_by_concurrent_writers_never_collide_or_tear(tmp_path):
    """Eight threads and two processes replace one file 50 times each: every read sees one whole
    version, no write fails on another's temporary file, and no temporary file is left."""
    import threading

    from vista_core import atomic

    target = tmp_path / "shared.json"
    atomic.write_json(target, {"writer": "init", "pad": "x" * 20_000})
    errors: list[BaseException] = []
    torn: list[str] = []

    def write(name: str) -> None:
        try:
            for k in range(50):
                atomic.write_json(target, {"writer": name, "k": k, "pad": "x" * 20_000})
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    def read(stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                json.loads(target.read_text())
            except ValueError as exc:
                torn.append(str(exc))

    code = ("import sys; from vista_core import atomic\n"
            "for k in range(50): atomic.write_json(sys.argv[1], {'writer': 'proc', 'k': k, 'pad': 'x' * 20000})")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(target)]) for _ in range(2)]
    stop = threading.Event()
    reader = threading.Thread(target=read, args=(stop,))
    reader.start()
    threads = [threading.Thread(target=write, args=(f"t{i}",)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [p.wait(60) for p in procs] == [0, 0]
    stop.set()
    reader.join()
    assert errors == [] and torn == []
    assert json.loads(target.read_text())["k"] == 49
    assert [p.name for p in tmp_path.iterdir()] == ["shared.json"]  # no temporary file left behind
    # a failed write removes its temporary file and keeps the old content
    with pytest.raises(ZeroDivisionError):
        with atomic.replacing(target) as tmp:
            tmp.write_text("half")
            1 / 0
    assert [p.name for p in tmp_path.iterdir()] == ["shared.json"] and json.loads(target.read_text())["k"] == 49
    with atomic.new_folder(tmp_path / "folder") as d:
        (d / "a").write_text("1")
    assert (tmp_path / "folder" / "a").read_text() == "1"
    with pytest.raises(FileExistsError):
        with atomic.new_folder(tmp_path / "folder"):
            pass


def test_a_killed_writers_temporary_is_swept_and_a_live_ones_is_kept(tmp_path):
    """A writer killed mid-write (SIGKILL: no cleanup runs) leaves its hidden temporary; taking the
    catalog's lock removes it, while a live writer's temporary (a process still writing) and
    another host's recent one stay; a temporary unchanged for an hour goes whatever wrote it."""
    import signal
    import time

    from vista_core.catalog.store import Catalog

    cat = Catalog(tmp_path / "cat")
    scores = tmp_path / "cat" / "scores"
    scores.mkdir(parents=True)
    code = ("import sys, time; from vista_core import atomic\n"
            "with atomic.replacing(sys.argv[1]) as tmp:\n"
            "    tmp.write_text('half'); print(tmp.name, flush=True); time.sleep(600)")
    killed = subprocess.Popen([sys.executable, "-c", code, str(scores / "part-a.parquet")], stdout=subprocess.PIPE, text=True)
    live = subprocess.Popen([sys.executable, "-c", code, str(scores / "part-b.parquet")], stdout=subprocess.PIPE, text=True)
    try:
        dead_tmp, live_tmp = scores / killed.stdout.readline().strip(), scores / live.stdout.readline().strip()
        assert dead_tmp.name.startswith(".part-a.parquet.") and dead_tmp.exists() and live_tmp.exists()
        killed.send_signal(signal.SIGKILL)
        killed.wait(30)
        assert dead_tmp.exists()  # nothing ran in the killed process
        other_host = scores / ".part-c.parquet.00000000-1-0123abcd.tmp"  # another host's writer, just now
        other_host.write_text("x")
        old = scores / ".part-d.parquet.0123456789ab.tmp"  # an older name, an hour untouched
        old.write_text("x")
        os.utime(old, (time.time() - 3700, time.time() - 3700))
        keep = scores / ".hidden-but-not-ours"
        keep.write_text("x")
        with cat.lock("test"):
            pass
        assert not dead_tmp.exists() and not old.exists()
        assert live_tmp.exists() and other_host.exists() and keep.exists()
    finally:
        live.kill()
        live.wait(30)
