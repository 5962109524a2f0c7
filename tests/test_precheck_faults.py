"""Every injectable fault, in every format that can hold it, gives exactly its reason code;
the clean twin (same seed, no fault) passes."""

import pytest

from vista_core.formats import read_source
from vista_core.precheck import precheck
from vista_core.synth.faults import FAULTS
from vista_core.synth.generate import SynthConfig, arms_for, damage, inject, synth_episode, write_episodes

CFG = SynthConfig(image_size=24, n_waypoints=2, fps=30.0)
PAIRS = [(f.name, w) for f in FAULTS.values() for w in f.writers]


def _write_and_check(tmp_path, writer, fault=None, seed=11):
    cfg = SynthConfig(**{**CFG.__dict__, "arms": arms_for(writer, True)})
    ep = synth_episode(seed, cfg)
    if fault:
        ep = inject(ep, fault, writer, seed=seed)
    path = write_episodes([ep], writer, tmp_path, "episode_0", fps=cfg.fps)
    if fault:
        damage(path, fault, seed=seed)
    results = [precheck(item) for item in read_source(path)]
    assert len(results) == 1, [r.episode_id for r in results]
    return results[0]


@pytest.mark.parametrize("fault,writer", PAIRS, ids=[f"{f}-{w}" for f, w in PAIRS])
def test_fault_gives_exactly_its_code(tmp_path, fault, writer):
    r = _write_and_check(tmp_path, writer, fault)
    assert r.reasons == [FAULTS[fault].code], r.details
    assert not r.passed and r.details and all(d.startswith(FAULTS[fault].code) for d in r.details)


@pytest.mark.parametrize("writer", sorted({w for _, w in PAIRS}))
def test_clean_twin_passes(tmp_path, writer):
    r = _write_and_check(tmp_path, writer, None)
    assert r.passed, r.details


def test_every_reason_code_has_an_injectable_fault():
    from vista_core.precheck import Reason

    assert {f.code for f in FAULTS.values()} == {r.value for r in Reason}


def test_unrepresentable_fault_is_refused():
    ep = synth_episode(1, CFG)
    with pytest.raises(ValueError, match="cannot be represented"):
        inject(ep, "time_gap", "umi_zarr")
