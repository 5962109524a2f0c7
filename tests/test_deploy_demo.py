"""`vista deploy demo` with the shipped example configuration: every robot reported, clean shutdown.

In its own module so that no other service (the module fixture of test_deploy_service) shares
the two CPU cores with it while it measures rates."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.slow, pytest.mark.serial]  # rate floors and stop times: run alone


def test_cli_demo_reports_every_robot_and_stops_cleanly(tmp_path, free_port):
    import json
    import os
    import subprocess
    import sys

    # the shipped example configuration, on a free port so parallel runs do not collide
    cfg = yaml.safe_load((REPO / "examples" / "deploy" / "demo.yaml").read_text())
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg["listen"], cfg["connect"], cfg["workdir"] = [ep], [ep], str(tmp_path / "work")
    path = tmp_path / "demo.yaml"
    path.write_text(yaml.safe_dump(cfg))
    # a relative --config path works (the processes run elsewhere)
    state = tmp_path / "state"
    tracked = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=REPO, capture_output=True, text=True)
    p = subprocess.run([str(Path(sys.executable).parent / "vista"), "deploy", "demo", "--seconds", "3", "--config", "demo.yaml", "--json"],
                       capture_output=True, text=True, timeout=300, env={**os.environ, "TMPDIR": str(tmp_path),
                                                                         "VISTA_STATE_DIR": str(state)}, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert set(out["robots"]) == {"rm75-1", "acone-1", "r1pro-1"}
    for r in out["robots"].values():
        assert {"commands_sent", "commands_rejected", "commands_late", "control_hz", "model_version"} <= set(r)
        assert r["control_hz"] > 0.9 * 20 and r["commands_rejected"] == 0 and r["model_version"] == "scripted"
    # every process shut down cleanly (one that did not: its exit code and the end of its log)
    unclean = {name: code for name, code in out["exit_codes"].items() if code != 0}
    assert not unclean, "; ".join(f"{name} exited {code}: ...{(Path(out['logs']) / f'{name}.log').read_text()[-1500:]}"
                                  for name, code in unclean.items())
    # each stopped within 5 s of its SIGTERM: the host first, then every satellite and robot, whose
    # router is gone by then
    assert set(out["stop_s"]) == set(out["exit_codes"]) and max(out["stop_s"].values()) <= 5.0, out["stop_s"]
    # the demo's secrets were made fresh in the state folder (0700), and went with the run; nothing in the
    # checkout changed (the processes ran in it)
    work = Path(out["logs"])
    assert work.parent == state and work.stat().st_mode & 0o777 == 0o700
    assert not (work / "keys").exists() and not list(state.rglob("*.key")) and not list(state.rglob("zenoh-users*"))
    after = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=REPO, capture_output=True, text=True)
    assert after.stdout == tracked.stdout, after.stdout
    # a normal run and stop log no ERROR line and no traceback
    for log in Path(out["logs"]).glob("*.log"):
        text = log.read_text()
        assert " ERROR " not in text and "Traceback" not in text, (log.name, text[-2000:])
