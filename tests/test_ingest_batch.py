"""One batch of the ingest (no Prefect, no Ray): what it tells the driver about the episodes that
failed the pre-check."""

from __future__ import annotations

import robots
from vista_core.ingest import list_refs, validate_batch
from vista_core.precheck import PrecheckConfig
from vista_core.replay.engine import ReplayParams
from vista_core.scoring.aggregate import ScoreParams
from vista_core.synth.generate import SynthConfig, inject, synth_episode, write_episodes


def test_a_batch_counts_its_precheck_failures_by_reason(tmp_path):
    cfg = SynthConfig(image_size=16, n_waypoints=1)
    write_episodes([synth_episode(1, cfg)], "fastumi_hdf5", tmp_path, "good", fps=30.0)
    for i, fault in enumerate(("time_gap", "time_gap")):
        write_episodes([inject(synth_episode(10 + i, cfg), fault, "fastumi_hdf5")], "fastumi_hdf5", tmp_path, f"gap{i}", fps=30.0)
    (tmp_path / "junk.hdf5").write_bytes(b"\x00garbage" * 100)
    res = validate_batch(list_refs(tmp_path), [str(robots.resolve("acone"))], PrecheckConfig(), ReplayParams(),
                         ScoreParams(), "run-1")
    assert (res.listed, res.passed, len(res.score_rows)) == (4, 1, 1)
    failed = [r for r in res.episode_rows if not r["precheck_passed"]]
    want: dict[str, int] = {}
    for r in failed:  # the episode rows are the record; the counts summarise them
        for code in r["reasons"]:
            want[code] = want.get(code, 0) + 1
    assert res.failed_reasons == want and want["unreadable_file"] == 1 and want["pose_gap"] == 2
