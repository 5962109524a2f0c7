"""select_and_export: a real Prefect flow; the output loads with lerobot's LeRobotDataset offline."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import score_into_catalog
from vista_core.catalog.query import query
from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

pytestmark = pytest.mark.slow
VISTA = str(Path(sys.executable).parent / "vista")


@pytest.fixture(scope="module")
def catalog(tmp_path_factory):
    """A catalog built with the library calls the ingest flow's tasks wrap (no Ray needed)."""
    root = tmp_path_factory.mktemp("exp")
    cfg = SynthConfig(image_size=16, n_waypoints=1)
    write_episodes([synth_episode(300 + k, cfg) for k in range(4)], "lerobot_v21", root / "raw", "ds", fps=30.0)
    write_episodes([synth_episode(310, cfg)], "fastumi_session", root / "raw", "s0", fps=60.0)  # own clocks, 60 Hz
    cat, _ = score_into_catalog(root / "raw", root / "catalog", ("rm75", "r1pro"), run_id="r1")
    return cat


def export(catalog, out, *args):
    proc = subprocess.run([VISTA, "export", catalog.root, "--out", out, "--json", *map(str, args)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout[proc.stdout.index("{"):])


def test_finetune_export_loads_with_lerobot(catalog, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    scores = {r["episode_id"]: r["S"] for r in query(catalog, "SELECT episode_id, S FROM scores WHERE embodiment = 'r1pro'").to_pylist()}
    threshold = sorted(scores.values())[1] + 1e-6  # keeps all but the two lowest
    expected = sorted(e for e, s in scores.items() if s >= threshold)
    stats = export(catalog, tmp_path / "ft", "--policy", "finetune", "--embodiment", "r1pro", "--threshold", threshold)
    assert stats["selected"] == len(expected) == 3
    ds = LeRobotDataset("vista/export", root=stats["dataset"])
    assert ds.num_episodes == 3 and ds.fps == 30
    sel = json.loads((Path(stats["dataset"]) / "meta" / "vista_selection.json").read_text())
    assert [e["episode_id"] for e in sel["episodes"]] == expected and sel["policy"] == "finetune"
    # frames: each episode on a 30 Hz clock over its own span
    eps = {r["episode_id"]: r for r in query(catalog, "SELECT episode_id, duration_s FROM episodes").to_pylist()}
    lengths = [int(ds.meta.episodes[i]["length"]) for i in range(3)]
    for eid, n in zip(expected, lengths):
        assert abs(n - (int(eps[eid]["duration_s"] * 30) + 1)) <= 1
    item = ds[0]
    assert tuple(item["observation.state"].shape) == (16,) and tuple(item["observation.images.left_wrist"].shape) == (3, 16, 16)
    recorded = query(catalog, f"SELECT episode_id FROM selections WHERE selection_id = '{sel['selection_id']}' ORDER BY 1").to_pylist()
    assert [r["episode_id"] for r in recorded] == expected


def test_pretrain_uses_s_cross(catalog, tmp_path):
    cross = query(catalog, "SELECT episode_id, S_cross FROM cross_scores").to_pylist()
    thr = sorted(r["S_cross"] for r in cross)[2]
    stats = export(catalog, tmp_path / "pt", "--threshold", thr)
    assert stats["selected"] == sum(r["S_cross"] >= thr for r in cross)


def test_export_reads_in_current_lerobot_dataset_streaming_and_viz(catalog, tmp_path):
    """A `vista export` folder as the current LeRobot reads it: ``LeRobotDataset`` (frames equal to
    the catalog's source episodes, features, stats, episode index), ``StreamingLeRobotDataset``
    (the same frames in order) and ``lerobot-dataset-viz`` (a rerun recording of an episode)."""
    import numpy as np
    import rerun as rr
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.streaming_dataset import StreamingLeRobotDataset

    from vista_core.formats import read_source

    stats = export(catalog, tmp_path / "ft", "--policy", "finetune", "--embodiment", "rm75", "--threshold", 0)
    root = Path(stats["dataset"])
    ds = LeRobotDataset("vista/export", root=root)
    sel = json.loads((root / "meta" / "vista_selection.json").read_text())["exported"]  # dataset episode k = sel[k]
    assert ds.num_episodes == len(sel) >= 4
    sources = {r["episode_id"]: r["source"] for r in query(catalog, "SELECT episode_id, source FROM episodes").to_pylist()}
    names = ds.meta.features["observation.state"]["names"]
    assert names[:3] == ["l_x", "l_y", "l_z"] and names[8:11] == ["r_x", "r_y", "r_z"] and names[7] == "l_gripper"
    assert ds.meta.features["observation.images.left_wrist"]["dtype"] == "video"
    # frame values: each exported episode is its source episode on the 30 Hz clock (the 30 Hz
    # LeRobot sources sample exactly there); state in float32
    cols = ds.hf_dataset.with_format("numpy")[:]  # every frame's columns, read once
    states = cols["observation.state"]
    for k, eid in enumerate(sel):
        if not eid.startswith("ds#"):
            continue
        (src,) = [e for e in read_source(Path(sources[eid])) if e.episode_id == eid]
        ep = ds.meta.episodes[k]
        lo, hi = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        assert hi - lo == src.n_samples
        assert (cols["episode_index"][lo:hi] == k).all()
        np.testing.assert_allclose(states[lo:hi, 0:3], src.arms["left"].position, atol=1e-6)
        np.testing.assert_allclose(states[lo:hi, 8:11], src.arms["right"].position, atol=1e-6)
        np.testing.assert_allclose(states[lo:hi, 7], src.arms["left"].gripper_width, atol=1e-6)
        frame = ds[lo + 3]["observation.images.left_wrist"].numpy()  # (3, S, S) in [0, 1]
        want = src.cameras["left_wrist"].frames.read([3])[0][..., :3].transpose(2, 0, 1) / 255.0
        assert np.abs(frame - want).mean() < 0.06  # two lossy video encodings apart
    # stats: written by lerobot's writer, equal to the frames' own moments
    np.testing.assert_allclose(ds.meta.stats["observation.state"]["mean"], states.mean(axis=0), atol=1e-5)
    np.testing.assert_allclose(ds.meta.stats["observation.state"]["max"], states.max(axis=0), atol=1e-6)
    # streaming: every frame once, the same values under the same (episode, frame) index
    streamed = {(int(item["episode_index"]), int(item["frame_index"])): item["observation.state"].numpy()
                for item in StreamingLeRobotDataset("vista/export", root=root, shuffle=False)}
    index = list(zip(cols["episode_index"].tolist(), cols["frame_index"].tolist()))
    assert sorted(streamed) == sorted(index)
    np.testing.assert_array_equal(np.stack([streamed[k] for k in index]), states)
    # lerobot-dataset-viz saves a recording of episode 1; rerun reads its state and camera entities
    out = tmp_path / "viz"
    proc = subprocess.run([str(Path(sys.executable).parent / "lerobot-dataset-viz"), "--repo-id", "vista/export", "--root", str(root),
                           "--episode-index", "1", "--save", "1", "--output-dir", str(out), "--num-workers", "0"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (rrd,) = out.glob("*.rrd")
    store = rr.chunk.RrdReader(str(rrd)).store()
    assert {"/observation.images.left_wrist", "/observation.images.right_wrist", "/state", "/action"} <= set(store.schema().entity_paths())
    ep1 = ds.meta.episodes[1]
    rows = sum(c.num_rows for c in store.stream() if c.entity_path == "/observation.images.left_wrist" and not c.is_static)
    assert rows == int(ep1["dataset_to_index"]) - int(ep1["dataset_from_index"])  # one image per frame of episode 1
