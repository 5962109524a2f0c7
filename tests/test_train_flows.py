"""Training through its front doors: the CLI (Prefect flows) and Ray Train with 2 DDP workers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from vista_core.learn.config import load_config
from vista_core.learn.trainer import train

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TINY = REPO / "examples" / "train" / "tiny.yaml"

pytestmark = pytest.mark.slow


def vista(*args: str, cwd: Path) -> dict:
    env = {**os.environ, "PREFECT_HOME": str(cwd / ".prefect"), "PREFECT_SERVER_ANALYTICS_ENABLED": "false"}
    p = subprocess.run([str(BIN / "vista"), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_cli_runs_both_stages_on_the_shipped_example(tmp_path):
    data = vista("train", "example-data", "example-data", "--json", cwd=tmp_path)
    assert data["episodes"] == 4 and (tmp_path / "example-data" / "lerobot" / "meta" / "info.json").exists()
    s1 = vista("train", "stage1", "--config", str(TINY), "--set", "steps=40", "--json", cwd=tmp_path)
    assert {"stage", "steps", "loss_first", "loss_last", "checkpoint"} <= set(s1)
    assert s1["stage"] == "stage1" and s1["steps"] == 40 and s1["loss_last"] < s1["loss_first"]
    s2 = vista("train", "stage2", "--config", str(TINY), "--set", "steps=40", "--json", cwd=tmp_path)
    assert s2["stage"] == "stage2" and s2["backbone_unchanged"] is True and s2["loss_last"] < s2["loss_first"]
    assert Path(s2["checkpoint"]).is_relative_to(tmp_path / "example-data" / "registry")
    pub = vista("train", "publish", "--registry", "example-data/registry", "--name", "tiny", "--json", cwd=tmp_path)
    assert pub["version"] == 2 and pub["announced"] is False
    idx = json.loads((tmp_path / "example-data" / "registry" / "tiny" / "registry.json").read_text())
    assert idx["published"] == 2 and [v["published"] for v in idx["versions"]] == [False, True]


def test_ray_train_two_workers_match_one_process(tmp_path):
    from tasks.train import absolute_paths, train_with_ray
    from vista_core.learn.example_data import make_example_data

    data = make_example_data(tmp_path / "data")
    over = [f"data.lerobot={data['lerobot']}", f"data.vqa={data['vqa']}", "steps=4", "log_every=1",
            "data.cache_samples=false", "optim.warmup_steps=0"]
    single: list[float] = []
    one = train(load_config(TINY, "stage1", [*over, f"registry={tmp_path / 'a'}"]), on_log=lambda m: single.append(m["loss"]))
    cfg = absolute_paths(load_config(TINY, "stage1", [*over, f"registry={tmp_path / 'b'}", "scale.num_workers=2",
                                                      "scale.cpus_per_worker=0.5"]))
    two = train_with_ray(cfg)
    assert two["workers"] == 2 and one["workers"] == 1
    # DDP averages the two half-batch gradients: the same update as one process on the whole batch
    assert two["loss_first"] == pytest.approx(single[0], rel=1e-5)
    assert two["loss_last"] == pytest.approx(single[-1], rel=1e-5)
    assert Path(two["checkpoint"]).exists()
