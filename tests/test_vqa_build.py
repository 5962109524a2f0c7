"""UMI-VQA end to end: `vista vqa build` (Prefect flow + Ray) on generated episodes with the
ground-truth annotator; the build stages against a local OpenAI-compatible server; the
perspective supplement."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from vista_core.formats.refs import list_refs
from vista_core.rotations import quat_to_matrix
from vista_core.synth.generate import SynthConfig, make_mixed_dataset
from vista_core.synth.scene import FisheyeCamera, Scene, SceneObject
from vista_core.vqa.build import VQAConfig, OpenAIParams, annotate_part, finalize, prepare_frames, prepare_supplement, load_supplement
from vista_core.vqa.clean import QA_REASONS, RESPONSE_REASONS
from vista_core.vqa.prompts import SUBSETS
from vista_core.vqa.shards import read_shards

from test_vqa_openai import ChatServer


def _check_manifest_adds_up(m):
    qa_level = {k: v for k, v in m["dropped"].items() if m["dropped_units"][k] == "qa_pair"}
    resp_level = {k: v for k, v in m["dropped"].items() if m["dropped_units"][k] == "response"}
    assert set(qa_level) <= set(QA_REASONS) and set(resp_level) <= set(RESPONSE_REASONS) | {"abstained", "no_truth"}
    assert m["n_qa_parsed"] == m["n_qa"] + sum(qa_level.values())
    assert m["n_responses"] == m["n_responses_accepted"] + sum(resp_level.values())
    assert m["n_frames_sampled"] == m["n_frames_after_dedup"] + sum(m["dedup_removed"].values())
    assert sum(m["subsets"].values()) == m["n_qa"]
    assert sum(s["rows"] for s in m["shard_details"]) == m["n_qa"]


@pytest.mark.slow
def test_cli_build_with_ground_truth(tmp_path, ray_cluster):
    src = tmp_path / "src"
    make_mixed_dataset(src, config=SynthConfig(image_size=64, n_waypoints=2))  # 64 px: every subset still gets questions
    out = tmp_path / "vqa"
    cmd = [sys.executable, "-m", "vista_cli.main", "vqa", "build", str(src), "--out", str(out), "--frames", "3", "--json",
           "--ray-address", ray_cluster]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads(r.stdout)
    for key in ("n_frames_sampled", "n_frames_after_dedup", "n_qa", "subsets", "dropped", "shards"):
        assert key in m
    _check_manifest_adds_up(m)
    assert set(m["subsets"]) == set(SUBSETS) and all(m["subsets"][s] > 0 for s in SUBSETS)
    assert m["n_episodes"] == 29  # the corrupt file is reported, not fatal
    failed = {f["episode_id"]: f["reason"] for f in m["episode_failures"]}
    assert failed["fastumi_hdf5/episode_2.hdf5"] == "unreadable_file"
    assert "slam_csv/episode_1/camera_trajectory.csv" in failed  # undecodable video
    rows = read_shards(out).to_pylist()
    assert len(rows) == m["n_qa"]

    # every box contains the visible part of its object, projected analytically
    frames = {f["image_id"]: f for p in (out / "_work" / "frames").glob("*.parquet") for f in pq.read_table(p).to_pylist()}
    checked = 0
    for row in rows:
        if row["subset"] != "object_grounding" or not row["question"].endswith(" in the image."):
            continue
        label = row["question"][len("Detect the "):-len(" in the image.")]
        box = json.loads(row["answer"])[0]["bbox_2d"]
        t = json.loads(frames[row["image_id"]]["truth"])
        objs = tuple(SceneObject(o["label"], tuple(o["center_xy"]), tuple(o["half_xy"]), o["yaw"], tuple(o["color"])) for o in t["objects"])
        cam = FisheyeCamera(width=t["camera"]["width"], height=t["camera"]["height"], fov_deg=t["camera"]["fov_deg"])
        pos, quat = np.array(t["position"]), np.array(t["quat_xyzw"])
        k = [o.label for o in objs].index(label)
        o = objs[k]
        g = np.linspace(-1, 1, 15)
        lx, ly = np.meshgrid(g * o.half_xy[0] * 0.999, g * o.half_xy[1] * 0.999)
        c, s = np.cos(o.yaw), np.sin(o.yaw)
        pw = np.stack([o.center_xy[0] + c * lx - s * ly, o.center_xy[1] + s * lx + c * ly, np.zeros_like(lx)], -1).reshape(-1, 3)
        uv = cam.project((pw - pos) @ quat_to_matrix(quat))
        labels = cam.label_map(Scene(objects=objs), pos, quat)
        col, rr = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        inside = (col >= 0) & (col < cam.width) & (rr >= 0) & (rr < cam.height)
        vis = np.zeros(len(uv), bool)
        vis[inside] = labels[rr[inside], col[inside]] == k
        assert vis.sum() > 0
        u, v = uv[vis, 0], uv[vis, 1]
        assert (u >= box[0]).all() and (u <= box[2]).all() and (v >= box[1]).all() and (v <= box[3]).all(), (row["question"], box)
        checked += 1
    assert checked >= 20

    # a re-run is idempotent: the same rows, nothing recomputed
    r2 = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert sorted(x["qa_id"] for x in read_shards(out).to_pylist()) == sorted(x["qa_id"] for x in rows)


def _vlm_reply(prompt: str) -> str:
    """A well-behaved VLM on a 0-1000 grid; one broken answer kind to exercise cleaning."""
    if "visual-grounding" in prompt:
        names = ["cup", "block", "towel", "sponge", "banana", "bowl", "jar", "box", "duck", "spoon"]
        return json.dumps([{"Question": f"Detect the {n}.", "Answer": [{"bbox_2d": [100 * k, 100, 100 * k + 90, 500], "label": n}]}
                           for k, n in enumerate(names)])
    if "point-grounding" in prompt:
        names = ["cup", "block", "towel", "sponge", "banana", "bowl", "jar", "box", "duck", "spoon"]
        pts = [[100 * k + 50, 500] for k in range(9)] + [[500, 1200]]  # the last point lies outside the image
        return json.dumps([{"Question": f"Which point on the {n} is the handle?", "Answer": [{"point_2d": p}]} for n, p in zip(names, pts)])
    if "exactly 4" in prompt:
        return json.dumps([{"Question": f"What about the {w}?", "Answer": f"It is the {w}."} for w in ["cup", "block", "towel", "sponge"]])
    if "8 in total" in prompt:
        return "```json\n" + json.dumps([{"Question": f"How far is the {w} from the cup?", "Answer": f"About {10 * k + 5} cm, {w} first."}
                                         for k, w in enumerate(["jar", "block", "towel", "sponge", "banana", "bowl", "duck", "spoon"])]) + "\n```"
    return "A cup next to a block on a table."


def test_build_stages_with_openai_endpoint(tmp_path, monkeypatch):
    src = tmp_path / "src"
    make_mixed_dataset(src, config=SynthConfig(image_size=48, n_waypoints=2), layout=(("lerobot_v30", 2),), faults=())
    server = ChatServer()
    try:
        original = server.httpd.RequestHandlerClass._handle

        def handle(self):
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            text = next(p["text"] for p in body["messages"][0]["content"] if p["type"] == "text")
            server.calls["n"] = server.calls.get("n", 0) + 1
            self._send(200, {"choices": [{"index": 0, "message": {"role": "assistant", "content": _vlm_reply(text)}}]})

        server.httpd.RequestHandlerClass._handle = handle
        cfg = VQAConfig(frames_per_view=2, annotator="openai",
                        openai=OpenAIParams(endpoint=server.url, model="test-vlm", coords="relative1000", concurrency=4))
        work = tmp_path / "work"
        s = prepare_frames(list_refs(src), cfg, work)
        part = next((work / "frames").glob("*.parquet"))
        rep = annotate_part(part, cfg, work)
        n_images = s["n_frames_after_dedup"]
        assert server.calls["n"] == 5 * n_images and rep["failed"] == 0
        m = finalize(work, tmp_path / "out", cfg, [s], [rep["part"]])
        _check_manifest_adds_up(m)
        assert m["dropped"] == {"point_out_of_image": n_images}
        assert m["subsets"] == {"captioning": n_images, "scene_state": 4 * n_images, "object_grounding": 10 * n_images,
                                "interaction_grounding": 9 * n_images, "spatial_reasoning": 8 * n_images}
        row = next(r for r in read_shards(tmp_path / "out").to_pylist() if r["subset"] == "object_grounding")
        assert json.loads(row["answer"])[0]["bbox_2d"] == [0.0, 4.8, 4.3, 24.0]  # 0-1000 grid -> pixels of a 48 px image
        # a second build pays for nothing: every reply comes from the ledger
        (work / "replies").joinpath(rep["part"].split("/")[-1]).unlink()
        annotate_part(part, cfg, work)
        assert server.calls["n"] == 5 * n_images
    finally:
        server.httpd.RequestHandlerClass._handle = original
        server.close()


def test_perspective_supplement_drops_pixel_coordinates(tmp_path):
    img = np.zeros((120, 160, 3), np.uint8)
    cv2.rectangle(img, (60, 40), (100, 80), (0, 0, 255), -1)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    lines = [{"image": "a.png", "question": "Is the red box left of the table edge?", "answer": "Yes, it is."},
             {"image": "a.png", "question": "Point to the red box.", "answer": "[(0.5, 0.5)]"},
             {"image": "a.png", "question": "Where is it?", "answer": [{"point_2d": [80, 60]}]},
             {"image": "a.png", "question": "Is the red box left of the table edge?", "answer": "Yes, it is."},
             {"image": "missing.png", "question": "q", "answer": "a"}]
    (tmp_path / "sup.jsonl").write_text("\n".join(json.dumps(x) for x in lines))
    cfg = VQAConfig()
    items = load_supplement(tmp_path / "sup.jsonl")
    s = prepare_supplement(items, cfg, tmp_path / "work")
    assert s["n_images"] == 1 and [f["reason"] for f in s["failures"]] == ["unreadable_image"]
    m = finalize(tmp_path / "work", tmp_path / "out", cfg, [], [], [s])
    assert m["subsets"]["spatial_supplement"] == 1
    assert m["dropped"] == {"pixel_coordinates": 2, "duplicate": 1, "unreadable_image": 1}
    row = read_shards(tmp_path / "out").to_pylist()[0]
    assert (row["width"], row["height"]) == (224, 224) and row["converted"]
    assert Counter(m["dropped_units"].values()) == Counter({"qa_pair": 2, "image": 1})


@pytest.mark.slow
def test_a_few_episodes_build_in_the_flows_own_process_like_on_ray(tmp_path, ray_cluster):
    """`--runner auto` (the default) builds 3 episodes without starting Ray; the shards equal a Ray run's."""
    import os
    import shutil
    import tempfile

    from vista_core.synth.generate import synth_episode, write_episodes

    src = tmp_path / "src"
    for k in range(3):
        write_episodes([synth_episode(40 + k, SynthConfig(image_size=96, n_waypoints=2))], "fastumi_hdf5", src, f"episode_{k}", fps=30.0)

    def build(out, *extra):
        ray_tmp = Path(tempfile.mkdtemp(prefix="vr-"))
        try:
            r = subprocess.run([sys.executable, "-m", "vista_cli.main", "vqa", "build", str(src), "--out", str(out), "--frames", "3",
                                "--json", *extra], capture_output=True, text=True, timeout=600, env={**os.environ, "RAY_TMPDIR": str(ray_tmp)})
            assert r.returncode == 0, r.stderr[-3000:]
            return json.loads(r.stdout), any(ray_tmp.rglob("session_*"))
        finally:
            shutil.rmtree(ray_tmp, ignore_errors=True)

    local, ray_started = build(tmp_path / "local")
    assert not ray_started and local["n_episodes"] == 3 and local["n_qa"] > 0
    on_ray, ray_started = build(tmp_path / "ray", "--runner", "ray", "--ray-address", ray_cluster)
    assert not ray_started  # the session's cluster, no local Ray of its own

    def qa(out):
        return sorted((r["image_id"], r["subset"], r["question"], r["answer"]) for r in read_shards(out).to_pylist())

    assert qa(tmp_path / "local") == qa(tmp_path / "ray")
    assert {k: local[k] for k in ("n_frames_sampled", "n_frames_after_dedup", "n_qa", "subsets")} == \
        {k: on_ray[k] for k in ("n_frames_sampled", "n_frames_after_dedup", "n_qa", "subsets")}
