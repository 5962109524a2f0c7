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
