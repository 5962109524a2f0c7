"""The tiny example dataset: a few synthetic dual-arm episodes as LeRobot v3.0 plus a UMI-VQA
build annotated from the scenes' ground truth — what ``examples/train/tiny.yaml`` trains on.

``DIR/lerobot``  LeRobot v3.0, 16-D UMI state/action, two 64 px fisheye wrist videos, 10 Hz
``DIR/vqa``      UMI-VQA shards + manifest (ground-truth annotator, five subsets)
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes


def make_example_data(out: str | Path, n_episodes: int = 4, image_size: int = 64, fps: int = 10, seed: int = 0,
                      frames_per_view: int = 3) -> dict[str, Any]:
    """Generate (or re-use, when complete) the example dataset under ``out``; returns a summary."""
    from vista_core.formats.refs import list_refs
    from vista_core.vqa import build

    out = Path(out)
    lerobot, vqa = out / "lerobot", out / "vqa"
    if not (lerobot / "meta" / "vista_selection.json").exists():
        shutil.rmtree(lerobot, ignore_errors=True)
        cfg = SynthConfig(fps=float(fps), image_size=image_size)
        eps = [synth_episode(seed + i, cfg, episode_id=f"example-{i:03d}") for i in range(n_episodes)]
        tmp = out / ".lerobot-tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        container = write_episodes(eps, "lerobot_v30", tmp, "lerobot", fps=float(fps))
        (container / "meta" / "vista_selection.json").write_text(json.dumps(
            {"policy": "example", "note": "synthetic example episodes, not from a catalog",
             "episodes": [{"episode_id": e.episode_id} for e in eps]}, indent=1))
        sidecars = list(tmp.glob("*.vista-scene.json"))
        container.rename(lerobot)
        for s in sidecars:  # the scene truth travels with the container it describes
            s.rename(out / s.name)
        shutil.rmtree(tmp, ignore_errors=True)
    if not (vqa / "manifest.json").exists():
        vcfg = build.VQAConfig(frames_per_view=frames_per_view, seed=seed, annotator="groundtruth")
        work = out / ".vqa-work"
        refs = list_refs(lerobot)
        summary = build.prepare_frames(refs, vcfg, work)
        part = work / "frames" / f"{summary['batch']}.parquet"
        replies = build.annotate_part(part, vcfg, work)
        build.finalize(work, vqa, vcfg, [summary], [replies["part"]])
        shutil.rmtree(work, ignore_errors=True)
    manifest = json.loads((vqa / "manifest.json").read_text())
    info = json.loads((lerobot / "meta" / "info.json").read_text())
    return {"lerobot": str(lerobot), "vqa": str(vqa), "episodes": int(info["total_episodes"]), "frames": int(info["total_frames"]),
            "qa_pairs": int(manifest["n_qa"])}
