"""Streaming training data (`vista_core/learn/stream.py`): the windowed shuffle order, and a bounded
memory over a generated UMI-VQA dataset of 200,000 QA pairs (`pytest -k 'learn and stream'`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vista_core.learn.stream import LRU, WindowedOrder

ROOT = Path(__file__).resolve().parents[1]


def test_learn_stream_order_visits_every_row_once_per_epoch_and_resumes_anywhere():
    sizes = [5, 3, 7, 1, 4, 6]
    starts = np.concatenate([[0], np.cumsum(sizes)])
    order = WindowedOrder(sizes, window=2, seed=3)
    n = sum(sizes)
    e0 = [order(p) for p in range(n)]
    e1 = [order(p) for p in range(n, 2 * n)]
    assert sorted(e0) == list(range(n)) and sorted(e1) == list(range(n)) and e0 != e1
    # deterministic by (seed, position): a fresh order (a resumed run) gives the same rows from any position on
    fresh = WindowedOrder(sizes, window=2, seed=3)
    assert [fresh(p) for p in range(2 * n - 1, n // 2, -1)] == (e0 + e1)[n // 2 + 1:][::-1]
    assert [WindowedOrder(sizes, window=2, seed=4)(p) for p in range(n)] != e0
    # bounded: the rows of one window come from at most `window` row groups
    group = lambda i: int(np.searchsorted(starts, i, side="right")) - 1  # noqa: E731
    seen, pos = [], 0
    for g in np.random.default_rng([3, 0]).permutation(len(sizes)).reshape(-1, 2):
        span = sizes[g[0]] + sizes[g[1]]
        seen.append({group(i) for i in e0[pos:pos + span]})
        assert seen[-1] == set(g.tolist())
        pos += span


def test_learn_stream_lru_is_bounded():
    cache = LRU(3)
    made = []
    for k in [1, 2, 3, 1, 4, 2]:
        cache.get(k, lambda k=k: made.append(k) or k)
    assert len(cache) == 3 and made == [1, 2, 3, 4, 2]  # 2 was evicted (least recently used) before it came back


def test_learn_stream_sampler_draws_vqa_slots_in_stream_order():
    from vista_core.learn.data import MixtureSampler

    order = WindowedOrder([4, 4, 4], window=1, seed=0)
    s = MixtureSampler(n_action=10, n_vqa=12, action_ratio=0.5, batch_size=4, seed=1, vqa_order=order)
    for step in (0, 5, 17):
        for j, (kind, i) in enumerate(s.indices(step)):
            if kind == "vqa":
                assert i == order(step * 4 + j)
    assert s.indices(17) == MixtureSampler(10, 12, 0.5, 4, 1, vqa_order=WindowedOrder([4, 4, 4], 1, 0)).indices(17)


MEMORY = r"""
import json, resource, sys, time
from pathlib import Path
import numpy as np, pyarrow as pa, pyarrow.parquet as pq, cv2
from vista_core.vqa.shards import SHARD_SCHEMA, write_manifest
from vista_core.learn.data import MixtureSampler, VQASource

out, n_rows, per_shard, group_rows = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
rng = np.random.default_rng(0)
jpegs = [cv2.imencode(".jpg", rng.integers(0, 255, (96, 96, 3), dtype=np.uint8))[1].tobytes() for _ in range(16)]
shards = []
for s in range(n_rows // per_shard):
    ids = np.arange(s * per_shard, (s + 1) * per_shard)
    cols = {"qa_id": [f"qa{i}" for i in ids], "image_id": [f"im{i // 4}" for i in ids],
            "image": [jpegs[i % 16] for i in ids], "image_format": ["jpeg"] * per_shard, "width": [96] * per_shard,
            "height": [96] * per_shard, "question": [f"What is in image {i}?" for i in ids],
            "answer": [f"Object {i}." for i in ids], "subset": ["scene"] * per_shard, "episode_id": ["ep"] * per_shard,
            "frame_index": ids.tolist(), "t_ns": ids.tolist(), "view": ["left"] * per_shard, "source": ["synth"] * per_shard,
            "annotator": ["groundtruth"] * per_shard, "model": [""] * per_shard, "prompt_version": ["1"] * per_shard,
            "coords": [""] * per_shard, "converted": [False] * per_shard}
    name = f"shard-{s:05d}-of-{n_rows // per_shard:05d}.parquet"
    pq.write_table(pa.Table.from_pydict(cols, schema=SHARD_SCHEMA), out / name, row_group_size=group_rows,
                   compression="zstd", use_dictionary=["image_format", "subset"])
    shards.append({"path": name, "rows": per_shard, "bytes": (out / name).stat().st_size})
write_manifest(out, {"n_qa": n_rows, "shard_details": shards, "shards": [s["path"] for s in shards]})
disk = sum(s["bytes"] for s in shards)

def rss_mb():
    return int(Path("/proc/self/status").read_text().split("VmRSS:")[1].split()[0]) / 1024

src = VQASource(out)
before, peak = rss_mb(), 0.0
sampler = MixtureSampler(0, len(src), 0.0, 50, seed=7, vqa_order=src.order(seed=7))
seen = np.zeros(len(src), dtype=np.int32)
t0 = time.perf_counter()
for step in range(len(src) // 50):
    for kind, i in sampler.indices(step):
        item = src[i]
        seen[i] += 1
        assert item["image"].shape == (96, 96, 3) and item["question"] == f"What is in image {i}?"
    if step % 200 == 0:
        peak = max(peak, rss_mb())
peak = max(peak, rss_mb())
print(json.dumps({"rows": len(src), "disk_mb": disk / 2**20, "rss_before_mb": before, "growth_mb": peak - before,
                  "each_once": bool((seen == 1).all()), "seconds": time.perf_counter() - t0,
                  "row_groups": len(src.rows.group_rows), "cached_images": len(src._images)}))
"""


@pytest.mark.slow
def test_learn_stream_memory_is_bounded_over_60k_qa_pairs(tmp_path):
    """One epoch over 60,000 QA pairs (96 px JPEG images, 4 shards, row groups of 500) through the
    sampler and VQASource: every pair once, and the process's resident memory grows by well under
    500 MB (the decoded images alone would take 1.6 GB if all were kept)."""
    proc = subprocess.run([sys.executable, "-c", MEMORY, str(tmp_path), "60000", "15000", "500"], capture_output=True,
                          text=True, timeout=1200, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    print(got)
    assert got["rows"] == 60_000 and got["row_groups"] == 120 and got["each_once"]
    assert got["growth_mb"] < 500, got


def test_learn_stream_builder_shards_are_row_groups_a_reader_can_hold(tmp_path):
    """The UMI-VQA builder writes row groups of ROW_GROUP_ROWS rows, and VQASource streams them."""
    import cv2
    import pyarrow.parquet as pq

    from vista_core.learn.data import VQASource
    from vista_core.vqa.shards import ROW_GROUP_ROWS, SHARD_SCHEMA, write_manifest, write_shards

    jpg = cv2.imencode(".jpg", np.full((8, 8, 3), 128, np.uint8))[1].tobytes()
    base = {name: None for name in SHARD_SCHEMA.names}
    rows = [{**base, "qa_id": f"q{i}", "image_id": f"i{i}", "image": jpg, "question": f"q {i}?", "answer": f"a {i}"}
            for i in range(2 * ROW_GROUP_ROWS + 10)]
    shards = write_shards(rows, tmp_path)
    write_manifest(tmp_path, {"shard_details": shards, "shards": [s["path"] for s in shards]})
    meta = pq.ParquetFile(tmp_path / shards[0]["path"]).metadata
    assert meta.num_row_groups == 3 and meta.row_group(0).num_rows == ROW_GROUP_ROWS
    src = VQASource(tmp_path, max_row_groups=1)
    order = src.order(seed=1)
    got = sorted(order(p) for p in range(len(src)))
    assert got == list(range(len(rows))) and src[7]["question"] == "q 7?" and src[7]["image"].shape == (8, 8, 3)
