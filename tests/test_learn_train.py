"""Training on the tiny example data: both stages overfit, stage 2 leaves the backbone bit-identical,
resume gives the uninterrupted run's losses, policy output respects normalization."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from vista_core.learn.checkpoint import Registry
from vista_core.learn.config import load_config
from vista_core.learn.example_data import make_example_data
from vista_core.learn.trainer import train

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "examples" / "train" / "tiny.yaml"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict:
    return make_example_data(tmp_path_factory.mktemp("example") / "data")


def cfg_for(data, registry, stage, *over):
    return load_config(TINY, stage, [f"data.lerobot={data['lerobot']}", f"data.vqa={data['vqa']}", f"registry={registry}", *over])


def test_example_data_is_a_lerobot_dataset_and_a_vqa_build(data):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("vista/export", root=data["lerobot"])
    assert ds.num_episodes == data["episodes"] == 4 and ds.fps == 10
    assert ds.meta.features["action"]["shape"] == (16,)
    manifest = json.loads((Path(data["vqa"]) / "manifest.json").read_text())
    assert manifest["n_qa"] == data["qa_pairs"] > 100 and all(n > 0 for n in manifest["subsets"].values())


def test_both_stages_overfit_and_stage2_freezes_the_backbone(data, tmp_path, caplog):
    import logging

    reg = tmp_path / "registry"
    with caplog.at_level(logging.INFO, logger="vista.train"):
        cfg1 = cfg_for(data, reg, "stage1", "steps=250", "log_every=50")
        s1 = train(cfg1)
    assert s1["stage"] == "stage1" and s1["version"] == 1
    assert s1["loss_last10"] < 0.65 * s1["loss_first10"], s1  # measured 6.2 -> 3.4
    # the loss at every log_every steps (and the last), named by run and stage, with rate and ETA; the curve
    # beside the weights
    lines = [r.getMessage() for r in caplog.records if r.name == "vista.train"]
    assert all(line.startswith(f"{cfg1.name} stage1 step ") for line in lines), lines
    assert [line.split()[3] for line in lines] == ["1/250", "51/250", "101/250", "151/250", "201/250", "250/250"]
    assert all("loss" in line and "ETA" in line for line in lines)
    curve = (Path(s1["checkpoint"]) / "loss.csv").read_text().splitlines()
    assert curve[0] == "step,loss" and len(curve) == 251 and (Path(s1["checkpoint"]) / "loss.png").stat().st_size > 5000

    s2 = train(cfg_for(data, reg, "stage2", "steps=250"))
    assert s2["version"] == 2 and s2["backbone_unchanged"] is True
    assert s2["loss_last10"] < 0.5 * s2["loss_first10"], s2  # measured 1.6 -> 0.5

    w1 = load_file(str(Path(s1["checkpoint"]) / "model.safetensors"))
    w2 = load_file(str(Path(s2["checkpoint"]) / "model.safetensors"))
    backbone = [k for k in w1 if k.startswith("backbone.")]
    assert len(backbone) > 20
    for k in backbone:
        assert torch.equal(w1[k], w2[k]), k
    assert any(not torch.equal(w1[k], w2[k]) for k in w1 if k.startswith("expert."))

    # the registry knows both, with their stages, and what data they were trained on
    idx = Registry(reg).index("tiny")
    assert [(v["version"], v["stage"]) for v in idx["versions"]] == [(1, "stage1"), (2, "stage2")]
    sel = json.loads((Path(s2["checkpoint"]) / "selection.json").read_text())
    assert sel["policy"] == "example" and len(sel["episodes"]) == 4

    # re-running a finished configuration trains nothing and returns the same version
    again = train(cfg_for(data, reg, "stage2", "steps=250"))
    assert again["reused"] is True and again["version"] == 2

    # a longer stage 1 continues its run (a new version); stage 2 from it is then a new run, not a re-use
    s1b = train(cfg_for(data, reg, "stage1", "steps=260"))
    assert s1b["resumed_from"].endswith("step-00000250") and s1b["steps_this_run"] == 10 and s1b["version"] == 3
    s2b = train(cfg_for(data, reg, "stage2", "steps=250"))
    assert s2b["reused"] is False and s2b["run_id"] != s2["run_id"] and s2b["version"] == 4
    w2 = load_file(str(Path(s2b["checkpoint"]) / "model.safetensors"))

    # fine-tune wants a strict per-robot export unless told otherwise
    with pytest.raises(ValueError, match="strictly validated export"):
        train(cfg_for(data, reg, "finetune", "steps=20", "data.require_strict=true"))
    # fine-tune: every parameter may move
    ft = train(cfg_for(data, reg, "finetune", "steps=20"))
    w3 = load_file(str(Path(ft["checkpoint"]) / "model.safetensors"))
    assert any(not torch.equal(w2[k], w3[k]) for k in backbone)


class Interrupt(Exception):
    pass


def test_resume_gives_the_uninterrupted_losses(data, tmp_path):
    over = ("steps=12", "checkpoint_every=5", "log_every=1", "data.cache_samples=false")
    full: list[float] = []
    train(cfg_for(data, tmp_path / "a", "stage1", *over), on_log=lambda m: full.append(m["loss"]))

    def stop_at_8(m):
        if m["step"] == 8:
            raise Interrupt()

    with pytest.raises(Interrupt):
        train(cfg_for(data, tmp_path / "b", "stage1", *over), on_log=stop_at_8)
    cfg = cfg_for(data, tmp_path / "b", "stage1", *over)
    from vista_core.learn.trainer import input_fingerprints

    points = Registry(tmp_path / "b").step_checkpoints("tiny", cfg.run_id(input_fingerprints(cfg, Registry(tmp_path / "b"))))
    assert [p.name for p in points] == ["step-00000005"]
    resumed: list[float] = []
    out = train(cfg, on_log=lambda m: resumed.append(m["loss"]))
    assert out["resumed_from"].endswith("step-00000005") and out["steps_this_run"] == 7
    assert resumed == full[5:]  # bit for bit: same weights, optimizer state, batches and draws
    # a shorter run of the same config starts from the newest resume point not past its end
    over_11 = tuple(o if o != "steps=12" else "steps=11" for o in over)
    short: list[float] = []
    out11 = train(cfg_for(data, tmp_path / "b", "stage1", *over_11), on_log=lambda m: short.append(m["loss"]))
    assert out11["resumed_from"].endswith("step-00000010") and out11["steps_this_run"] == 1
    assert short == full[10:11]


def test_policy_output_respects_normalization(data, tmp_path):
    from vista_core.learn.data import ActionSource
    from vista_core.learn.policy import VistaPolicy

    out = train(cfg_for(data, tmp_path / "r", "stage2", "steps=2", "init_from=null"))
    pol = VistaPolicy(out["checkpoint"])
    with torch.no_grad():  # zero velocity: the sample stays at the noise; zero noise -> normalized 0
        pol.model.expert.action_out_proj.weight.zero_()
        pol.model.expert.action_out_proj.bias.zero_()
    item = ActionSource(data["lerobot"], pol.horizon)[30]
    images = [(im.permute(1, 2, 0).numpy() * 255).astype(np.uint8) for im in item["images"]]
    noise = torch.zeros(1, pol.horizon, pol.model.cfg.action_dim)
    chunk = pol.infer([{"images": images, "state": item["state"], "task": item["task"]}], noise=noise)[0]
    st = pol.pre.action_stats
    mid = (st.q01 + st.q99) / 2  # denormalize(0)
    expected = np.where(pol.pre.delta_mask, item["state"] + mid, mid)
    assert chunk.shape == (pol.horizon, 16)
    np.testing.assert_allclose(chunk, np.broadcast_to(expected, chunk.shape), atol=1e-6)


def test_a_rerun_shorter_than_every_kept_checkpoint_trains_from_the_start_or_the_newest_point_before(data, tmp_path):
    """After a 12-step run keeping the points at 8 and 12, steps=4 starts over (nothing kept at or
    before 4) and steps=10 resumes from 8; neither deletes what it saved or what the longer run kept."""
    over = ("checkpoint_every=4", "keep_checkpoints=2", "log_every=1", "data.cache_samples=false")
    reg = tmp_path / "reg"
    full: list[float] = []
    train(cfg_for(data, reg, "stage1", "steps=12", *over), on_log=lambda m: full.append(m["loss"]))
    cfg4 = cfg_for(data, reg, "stage1", "steps=4", *over)
    from vista_core.learn.trainer import input_fingerprints

    run_id = cfg4.run_id(input_fingerprints(cfg4, Registry(reg)))
    assert [p.name for p in Registry(reg).step_checkpoints("tiny", run_id)] == ["step-00000008", "step-00000012"]
    short: list[float] = []
    out4 = train(cfg4, on_log=lambda m: short.append(m["loss"]))
    assert out4["resumed_from"] is None and out4["steps_this_run"] == 4 and Path(out4["checkpoint"]).exists()
    assert len(short) == 4
    out10 = train(cfg_for(data, reg, "stage1", "steps=10", *over))
    assert out10["resumed_from"].endswith("step-00000008") and out10["steps_this_run"] == 2
    assert [p.name for p in Registry(reg).step_checkpoints("tiny", run_id)] == \
        ["step-00000008", "step-00000010", "step-00000012"]  # the newest 2 at or before 10, and the longer run's 12
