"""`vista view`: rerun recordings of an episode and of its replay, checked with rerun's own tools
(`rerun rrd verify`) and reader (``rerun.chunk.RrdReader``: rerun >= 0.4x replaced ``rerun.dataframe``
with the chunk API, and its DataFusion query layer with an optional extra), against known answers."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import robots
from vista_core import view
from vista_core.formats import read_source
from vista_core.precheck import precheck
from vista_core.replay.engine import ReplayParams, score_episode
from vista_core.synth.generate import SynthConfig, inject, synth_episode, write_episodes

BIN = Path(sys.executable).parent
CFG = SynthConfig(image_size=16, n_waypoints=1)


def chunks(rrd: Path):
    import rerun as rr

    return list(rr.chunk.RrdReader(str(rrd)).store().stream())


def blueprint_origins(rrd: Path) -> set[str]:
    """The space origins of the views in the file's default blueprint (its blueprint store)."""
    import rerun as rr

    reader = rr.chunk.RrdReader(str(rrd))
    (entry,) = reader.blueprints()
    out = set()
    for c in reader.store(store=entry).stream():
        batch = c.to_record_batch()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            out |= {v[0] for v in batch.column("ViewBlueprint:space_origin").to_pylist() if v}
    return out


def entities(rrd: Path) -> set[str]:
    import rerun as rr

    return set(rr.chunk.RrdReader(str(rrd)).store().schema().entity_paths())


def column(rrd: Path, entity: str, component: str):
    """(t seconds, values) of one component of ``entity`` on the ``t`` timeline: every row
    logged, in time order (rows at the same time keep their logging order)."""
    rows = []
    for c in chunks(rrd):
        if c.entity_path != entity or c.is_static:
            continue
        batch = c.to_record_batch()
        name = next((n for n in batch.schema.names if n.endswith(f":{component}")), None)  # "Archetype:component"
        if name is None or "t" not in batch.schema.names:
            continue
        t = batch.column("t").to_numpy().astype("timedelta64[ns]").astype(np.int64) / 1e9
        rows += [(float(ti), bytes(rid), v) for ti, rid, v in zip(t, batch.column("rerun.controls.RowId").to_pylist(),
                                                               batch.column(name).to_pylist())]
    rows.sort(key=lambda r: (r[0], r[1]))
    return np.array([r[0] for r in rows]), [r[2] for r in rows]


def verify(rrd: Path) -> None:
    proc = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    write_episodes([synth_episode(700, CFG)], "fastumi_hdf5", root, "episode_ok", fps=30.0)
    write_episodes([inject(synth_episode(701, CFG), "time_gap", "fastumi_hdf5")], "fastumi_hdf5", root, "episode_gap", fps=30.0)
    return root


def test_episode_recording_holds_video_path_gripper_and_findings(raw, tmp_path):
    ep = next(iter(read_source(raw / "episode_gap.hdf5")))
    pc = precheck(ep)
    assert not pc.passed and "pose_gap" in pc.reasons
    out = view.record(ep, pc).save(tmp_path / "ep.rrd")
    verify(out)
    ents = entities(out)
    for arm in ep.arms:
        assert {f"/episode/world/{arm}/path", f"/episode/world/{arm}/tcp", f"/episode/gripper/{arm}"} <= ents
    assert {f"/episode/camera/{c}" for c in ep.cameras} <= ents and "/episode/precheck" in ents
    # the pose-gap finding sits on the timeline where the gap begins (the detail's time, from the first sample)
    t, texts = column(out, "/episode/precheck", "text")
    detail = next(d for d in pc.details if d.startswith("pose_gap"))
    assert len(pc.details) == 2  # one per arm, at the same time
    t_gap = float(re.search(r"after t=(\d+\.\d+)s", detail).group(1)) - min(a.t_ns[0] for a in ep.arms.values()) / 1e9
    at = [t[i] for i, x in enumerate(texts) if x and x[0] in pc.details and x[0].startswith("pose_gap")]
    assert len(at) == 2 and at == pytest.approx([t_gap, t_gap], abs=1e-6) and t_gap > 0.1  # both arms' findings
    assert any(x and x[0].startswith("pre-check FAILED: pose_gap") for x in texts)
    # the TCP frame moves along the recorded positions (round trip, tracking frame)
    arm = next(iter(ep.arms))
    t_tcp, trans = column(out, f"/episode/world/{arm}/tcp", "translation")
    track = ep.arms[arm]
    want = track.position[track.usable()]
    assert len(trans) == len(want) and np.allclose(np.array([x[0] for x in trans]), want, atol=1e-6)


def test_replay_recording_moves_the_robot_and_names_the_closest_pair(raw, tmp_path):
    ep = next(iter(read_source(raw / "episode_ok.hdf5")))
    emb = robots.load("rm75")
    res = score_episode(ep, emb, ReplayParams(keep_diagnostics=True))
    out = view.record(ep, precheck(ep), emb, res).save(tmp_path / "replay.rrd")
    verify(out)
    ents = entities(out)
    for arm in [a for a in ("left", "right") if f"{a}_desired" in res.diagnostics]:
        assert {f"/replay/{arm}/desired", f"/replay/{arm}/reached", f"/replay/{arm}/desired_now",
                f"/plots/tracking/{arm}/pos_err_mm", f"/plots/score/fidelity_{arm}"} <= ents
    joints = [j for a in emb.arms.values() for j in a.joint_names]
    assert {f"/plots/utilisation/velocity/{j}" for j in joints} <= ents
    assert {f"/plots/utilisation/position/{j}" for j in joints} <= ents
    assert {"/replay/closest_pair", "/replay/verdict", "/plots/collision/min_distance_mm"} <= ents
    # the layout travels in the file: one view per camera, the replay scene, the plots and the log
    assert blueprint_origins(out) == {"/replay", "/plots/tracking", "/plots/utilisation", "/plots/collision", "/plots/score",
                                      "/episode/gripper", "/"} | {f"/episode/camera/{c}" for c in ep.cameras}
    # a moving link's pose at every tick is the forward kinematics of the replayed joints
    import mujoco

    body = emb.model.body(emb.model.jnt_bodyid[emb.model.dof_jntid[emb.arms["left"].dof_adr[3]]]).name
    t, trans = column(out, f"/replay/robot/{body}", "translation")
    assert len(t) == res.n_ticks
    d = emb.make_data()
    for k in (0, res.n_ticks // 2, res.n_ticks - 1):
        d.qpos[:] = res.diagnostics["qpos"][k]
        mujoco.mj_kinematics(emb.model, d)
        assert np.allclose(trans[k][0], d.xpos[emb.model.body(body).id], atol=1e-6)
    # the closest pair is labelled with the pair the replay measured and its distance
    t, labels = column(out, "/replay/closest_pair", "labels")
    k = int(np.argmin(res.diagnostics["min_pair_distance_m"]))
    pair = str(res.diagnostics["min_pair"][k]).replace("|", " - ")
    assert labels[k] and labels[k][0] == f"{pair}: {1000 * res.diagnostics['min_pair_distance_m'][k]:.0f} mm"
    _, texts = column(out, "/replay/verdict", "text")
    assert any(x and x[0] == f"cause: {res.cause}" for x in texts)


@pytest.mark.slow
def test_cli_view_writes_rrd_files(raw, tmp_path):
    vista = str(BIN / "vista")
    out = tmp_path / "ep.rrd"
    proc = subprocess.run([vista, "view", str(raw / "episode_ok.hdf5"), "--embodiment", "acone", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    verify(out)
    assert any(e.startswith("/replay/robot/") for e in entities(out))
    bad = subprocess.run([vista, "view", str(raw / "episode_gap.hdf5"), "--embodiment", "acone", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "fails the pre-check (pose_gap)" in bad.stderr and len(bad.stderr.splitlines()) == 1


@pytest.mark.slow
def test_cli_view_of_a_catalog_shows_its_worst_replays(raw, tmp_path):
    from conftest import score_into_catalog

    _, res = score_into_catalog(raw, tmp_path / "catalog", ("rm75", "acone"))
    worst = min(res.score_rows, key=lambda r: r["S"])
    proc = subprocess.run([str(BIN / "vista"), "view", str(tmp_path / "catalog"), "--worst", "2", "--out", str(tmp_path / "worst")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    files = sorted((tmp_path / "worst").glob("*.rrd"))
    assert [f.name for f in files][0] == f"01-{worst['embodiment']}-{worst['episode_id']}.rrd" and len(files) == 2
    for f in files:
        verify(f)
    # replayed again at the same settings: the same S as the catalog's
    assert f"S {worst['S']:.1f} in the catalog, {worst['S']:.1f} replayed now" in proc.stderr
