"""`--set` overrides that cannot surprise: stage sections mean their stage, unknown keys are refused
naming the nearest valid ones (in the file too), and the CLI says so in one line with exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from vista_core.learn.config import ConfigKeyError, load_config

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "examples" / "train" / "tiny.yaml"
VISTA = str(Path(sys.executable).parent / "vista")


def test_a_stage_section_override_means_that_stage():
    assert load_config(TINY, "stage1").steps == 300
    assert load_config(TINY, "stage1", ["stage1.steps=60"]).steps == 60
    assert load_config(TINY, "stage1", ["stage2.steps=60"]).steps == 300  # another stage's: valid, not this run's
    assert load_config(TINY, "stage2", ["stage2.steps=60", "steps=7"]).steps == 7  # later wins
    assert load_config(TINY, "finetune", ["finetune.optim.lr=0.01"]).optim.lr == 0.01


@pytest.mark.parametrize("item, hint", [("bogus.key=1", "valid keys here: batch_size"), ("optim.lrr=1", "did you mean optim.lr"),
                                        ("stage1.stepz=3", "did you mean steps"), ("model.vision.widht=3", "model.vision.hidden_size"),
                                        ("stage1=3", "a stage section takes keys")])
def test_unknown_keys_are_refused_with_the_nearest_valid_ones(item, hint):
    with pytest.raises(ConfigKeyError, match=hint.replace(".", r"\.")):
        load_config(TINY, "stage1", [item])


def test_a_typo_in_the_file_is_refused_too(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(TINY.read_text().replace("checkpoint_every:", "checkpoint_evry:"))
    with pytest.raises(ConfigKeyError, match="checkpoint_evry.*did you mean checkpoint_every"):
        load_config(bad, "stage1")


def test_the_cli_refuses_an_unknown_key_in_one_line(tmp_path):
    p = subprocess.run([VISTA, "train", "stage1", "--config", str(TINY), "--set", "bogus.key=1"], capture_output=True,
                       text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "unknown key 'bogus'" in p.stderr, p.stderr
