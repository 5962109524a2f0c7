"""Sources and the catalog on object storage, against a real S3-compatible HTTP server on 127.0.0.1.

The server is moto's standalone server (``python -m moto.server``, a dev dependency); the client
is the project's own (pyarrow's S3 filesystem, configured from the standard ``AWS_*``
variables), so the real S3 code runs: listing, ranged and whole reads, PUTs, copies, deletes.
``pytest -k s3`` selects these tests.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.fs as pafs
import pytest

from vista_core import objectstore
from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

VISTA = str(Path(sys.executable).parent / "vista")


@pytest.fixture(scope="module")
def s3_server(tmp_path_factory):
    """An S3 server on a free loopback port; yields its endpoint URL."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = open(tmp_path_factory.mktemp("moto") / "moto.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                            stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                pytest.fail(f"moto server did not start: {Path(log.name).read_text()[-2000:]}")
            time.sleep(0.2)
    yield f"http://127.0.0.1:{port}"
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
    log.close()


@pytest.fixture
def s3_env(s3_server, tmp_path, monkeypatch):
    """This process (and every process it starts) talks to the test server; a fresh bucket."""
    env = {"AWS_ENDPOINT_URL": s3_server, "AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test",
           "AWS_REGION": "us-east-1", "VISTA_CACHE": str(tmp_path / "cache")}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.delenv("AWS_ENDPOINT_URL_S3", raising=False)
    bucket = f"vista-{os.getpid()}-{time.monotonic_ns() % 10**9}"
    admin = pafs.S3FileSystem(endpoint_override=s3_server.split("://")[1], scheme="http", region="us-east-1",
                              access_key="test", secret_key="test", allow_bucket_creation=True)
    admin.create_dir(bucket)
    return {"env": env, "bucket": bucket, "fs": admin}


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    """Good episodes of three formats beside a truncated HDF5 file."""
    root = tmp_path_factory.mktemp("raw")
    cfg = SynthConfig(image_size=16, n_waypoints=1)
    write_episodes([synth_episode(301, cfg), synth_episode(302, cfg)], "umi_zarr", root / "umi", "session", fps=30.0)
    write_episodes([synth_episode(303, cfg)], "fastumi_hdf5", root / "h5", "episode_0", fps=30.0)
    one_arm = SynthConfig(image_size=16, n_waypoints=1, arms=("right",))
    write_episodes([synth_episode(304, one_arm)], "slam_csv", root / "slam", "demo_0", fps=30.0)
    good = root / "h5" / "episode_0.hdf5"
    (root / "h5" / "episode_cut.hdf5").write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    return root


def upload(s3, local: Path, uri: str) -> None:
    pafs.copy_files(str(local), uri[len("s3://"):], source_filesystem=pafs.LocalFileSystem(), destination_filesystem=s3)


def test_s3_source_lists_and_reads_like_the_local_copy_and_the_catalog_heals_and_locks(s3_env, raw):
    """Known answer: the same episodes, ids, pre-check outcomes and scores as the local folder."""
    import robots
    from vista_core import ingest
    from vista_core.catalog.query import known_state, query, summary
    from vista_core.catalog.store import Catalog, CatalogLocked
    from vista_core.precheck import PrecheckConfig
    from vista_core.replay.engine import ReplayParams
    from vista_core.scoring.aggregate import ScoreParams

    b = s3_env["bucket"]
    upload(s3_env["fs"], raw, f"s3://{b}/raw")
    remote = ingest.list_refs(f"s3://{b}/raw")
    local = ingest.list_refs(raw)
    assert [r.episode_id for r in remote] == [r.episode_id for r in local] and len(remote) == 5
    assert all(r.container.startswith(f"s3://{b}/raw/") for r in remote)
    # listing stood in for the video with an empty file; it never downloaded it
    listing = next(Path(s3_env["env"]["VISTA_CACHE"], "listing").iterdir())
    assert [p.stat().st_size for p in listing.rglob("raw_video.mp4")] == [0]

    folder = [str(robots.resolve("acone"))]
    args = (PrecheckConfig(), ReplayParams(), ScoreParams(), "run-s3-1")
    got = ingest.validate_batch(remote, folder, *args)
    want = ingest.validate_batch(local, folder, *args)
    assert {r["episode_id"]: (r["precheck_passed"], r["reasons"], r["content_hash"]) for r in got.episode_rows} == \
        {r["episode_id"]: (r["precheck_passed"], r["reasons"], r["content_hash"]) for r in want.episode_rows}
    assert {r["episode_id"]: r["S"] for r in got.score_rows} == {r["episode_id"]: r["S"] for r in want.score_rows}
    assert len(got.score_rows) == 4
    assert {r["episode_id"]: r["source"] for r in got.episode_rows}["h5/episode_cut.hdf5"] == f"s3://{b}/raw/h5/episode_cut.hdf5"
    assert not list(Path(s3_env["env"]["VISTA_CACHE"], "episodes").glob("*/*")), "staged copies are removed after reading"

    cat = Catalog(f"s3://{b}/catalog")
    cat.append("episodes", got.episode_rows, "run-s3-1")
    part = cat.append("scores", got.score_rows, "run-s3-1")
    assert str(part).startswith(f"s3://{b}/catalog/scores/part-")
    s = summary(Catalog(f"s3://{b}/catalog"))
    assert (s["episodes"], s["precheck_passed"], s["reasons"]) == (5, 4, {"unreadable_file": 1})
    assert s["scores"][0]["n"] == 4
    assert sorted(query(cat, "SELECT episode_id FROM scores").column("episode_id").to_pylist()) == \
        sorted(r["episode_id"] for r in want.score_rows)
    with pytest.raises(Exception, match="Permission Error|disabled"):
        query(cat, "SELECT * FROM read_csv('/etc/passwd')")

    # a truncated part is quarantined with its reason; the good table beside it is untouched
    loc = objectstore.Location(str(part))
    loc.write_bytes(loc.read_bytes()[:100])
    healed = Catalog(f"s3://{b}/catalog")
    assert healed.read("scores").num_rows == 0 and healed.read("episodes").num_rows == 5
    q = summary(healed)["quarantined"]
    assert [(x["table"], x["part"]) for x in q] == [("scores", loc.name)] and "footer" in q[0]["reason"]
    assert known_state(healed)["h5/episode_0.hdf5"].scored == frozenset()  # so the next ingest replays it

    # one writer at a time; the lock is gone afterwards
    with healed.lock("first"):
        with pytest.raises(CatalogLocked, match="being written by first"):
            with Catalog(f"s3://{b}/catalog").lock("second", wait_s=0):
                pass
    assert not objectstore.Location(f"s3://{b}/catalog/.lock").exists()


@pytest.mark.slow
def test_s3_ingest_flow_is_idempotent_and_exports_from_object_storage(s3_env, raw, tmp_path):
    """The CLI's ingest flow (real Prefect, real local Ray) with source and catalog on S3."""
    b = s3_env["bucket"]
    upload(s3_env["fs"], raw, f"s3://{b}/raw")
    env = {**os.environ, **s3_env["env"]}

    def vista(*args: str) -> dict:
        proc = subprocess.run([VISTA, *args, "--json"], capture_output=True, text=True, timeout=900, env=env)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return json.loads(proc.stdout[proc.stdout.index("{"):])

    ingest = ("ingest", f"s3://{b}/raw", "--catalog", f"s3://{b}/catalog", "--embodiment", "acone", "--ray-num-cpus", "2")
    first = vista(*ingest)
    failed = subprocess.run([VISTA, "catalog", "query", f"s3://{b}/catalog", "SELECT episode_id, details FROM episodes "
                             "WHERE NOT precheck_passed ORDER BY 1"], capture_output=True, text=True, timeout=300, env=env).stdout
    assert (first["listed"], first["precheck_failed"], first["replays"]) == (5, 1, 4), failed
    assert first["catalog"] == f"s3://{b}/catalog" and first["report"].startswith(f"s3://{b}/catalog/reports/")
    parts = [i.path for i in s3_env["fs"].get_file_info(pafs.FileSelector(f"{b}/catalog", recursive=True))
             if i.type == pafs.FileType.File and "/part-" in i.path]
    assert parts and all(p.endswith(".parquet") for p in parts)

    # idempotent: nothing new to read into the catalog, nothing replayed (in the flow's own process:
    # the re-run has no replay to give a Ray)
    again = vista(*ingest[:-2])
    assert again["runner"] == "local"
    assert (again["replays"], again["episode_rows_written"], again["skipped_already_scored"]) == (0, 0, 4)

    s = vista("catalog", "summary", f"s3://{b}/catalog")
    assert (s["episodes"], s["precheck_passed"]) == (5, 4) and s["scores"][0]["n"] == 4

    out = tmp_path / "export"
    ex = vista("export", f"s3://{b}/catalog", "--out", str(out), "--threshold", "0")
    assert ex["selected"] == 4 and ex["exported"] == 4 and not ex["skipped"]
    assert json.loads((out / "meta" / "info.json").read_text())["total_episodes"] >= 1
    assert not list(Path(s3_env["env"]["VISTA_CACHE"], "episodes").glob("*/*")), "export removes its staged copies"
