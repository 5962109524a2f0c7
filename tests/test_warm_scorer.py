"""The warm scorer (``vista warm``): ``vista score`` and ``vista precheck`` run in a resident
process exactly as they run cold -- same output, errors and exit codes -- and only for the code
and the user it was started for."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

VISTA = str(Path(sys.executable).parent / "vista")


def run(env, *args, timeout=300):
    return subprocess.run([VISTA, *map(str, args)], capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture()
def warm_env(tmp_path):
    env = {**os.environ, "VISTA_WARM_DIR": str(tmp_path / "warm")}
    env.pop("VISTA_WARM", None)
    yield env
    run(env, "warm", "stop", timeout=60)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    root = tmp_path_factory.mktemp("warm-src")
    write_episodes([synth_episode(3, SynthConfig(image_size=16, n_waypoints=1))], "umi_zarr", root, "one", fps=30.0)
    (root / "junk.hdf5").write_bytes(b"\x00garbage" * 100)
    return root


def served(env) -> int:
    (info,) = json.loads(run(env, "warm", "status", "--json").stdout)
    return info["served"]


def test_score_and_precheck_run_warm_as_they_run_cold(warm_env, source):
    started = run(warm_env, "warm", "start", "--idle-minutes", "5", "--json")
    assert started.returncode == 0, started.stderr
    assert json.loads(started.stdout)["already_running"] is False
    assert json.loads(run(warm_env, "warm", "start", "--idle-minutes", "5", "--json").stdout)["already_running"] is True
    cold_env = {**warm_env, "VISTA_WARM": "0"}
    for argv in (("score", source, "--embodiment", "acone", "--json"), ("precheck", source),
                 ("score", source / "nope", "--embodiment", "acone"), ("score", source, "--embodiment", "acone", "--weights", "1,1,2")):
        before = served(warm_env)
        warm, cold = run(warm_env, *argv), run(cold_env, *argv)
        assert served(warm_env) == before + 1, argv  # the warm one was served by the scorer, the cold one not
        assert (warm.returncode, warm.stderr) == (cold.returncode, cold.stderr), argv
        if argv[-1] == "--json":
            w, c = json.loads(warm.stdout), json.loads(cold.stdout)
            for row in w + c:
                row.pop("scored_at", None)
            assert w == c and {r["episode_id"] for r in w} == {"one.zarr.zip#0000", "junk.hdf5"}
        else:
            assert warm.stdout == cold.stdout, argv
    assert [r.returncode for r in (warm, cold)] == [2, 2] and "sum to 3" in warm.stderr
    assert run(warm_env, "warm", "stop").stdout.strip() == "stopped 1 warm scorer"
    assert json.loads(run(warm_env, "warm", "status", "--json").stdout) == []
    assert run(warm_env, "score", source, "--embodiment", "acone").returncode == 0  # cold again


def test_a_scorer_of_other_code_is_not_used(warm_env, source):
    assert run(warm_env, "warm", "start", "--idle-minutes", "5").returncode == 0
    folder = Path(warm_env["VISTA_WARM_DIR"])
    (sock,) = folder.glob("scorer-*.sock")
    sock.rename(folder / "scorer-0123456789abcdef0123.sock")  # as if this checkout had changed since it started
    assert run(warm_env, "precheck", source).returncode == 0
    (info,) = json.loads(run(warm_env, "warm", "status", "--json").stdout)
    assert info["current"] is False and info["served"] == 0
    assert "runs other code" in run(warm_env, "warm", "status").stdout


def test_a_folder_others_may_enter_is_refused(tmp_path, source):
    folder = tmp_path / "shared"
    folder.mkdir(mode=0o755)
    folder.chmod(0o755)
    env = {**os.environ, "VISTA_WARM_DIR": str(folder)}
    env.pop("VISTA_WARM", None)
    p = run(env, "warm", "start")
    assert p.returncode == 2 and "is not a private folder" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not list(folder.iterdir())
    assert run(env, "precheck", source).returncode == 0  # a plain run just runs cold
