"""UMI-VQA frame throughput: decode -> de-dup -> fisheye conversion, frames per second.

Writes synthetic dual-arm episodes as a LeRobot v3 dataset (H.264/AV1 mp4 wrist videos, the
common case), then times, per stage, what ``prepare_frames`` does: seeded frame sampling with
video decoding, perceptual-hash de-duplication, and the paper's fisheye mapping (with
``--convert``-style conversion of every kept frame) -- with the remap maps cached per image size
against a baseline that recomputes them for every frame, in the same run.

Usage: python benchmarks/vqa_throughput.py [--episodes 8] [--size 224] [--frames 16]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--size", type=int, default=224, help="wrist image side (px)")
    ap.add_argument("--frames", type=int, default=16, help="frames per view and episode")
    args = ap.parse_args()

    from vista_core.formats import read_source
    from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes
    from vista_core.vqa.dedup import dedup_frames
    from vista_core.vqa.fisheye import AnalyticFisheye, paper_maps
    from vista_core.vqa.sampling import sample_frames

    tmp = Path(tempfile.mkdtemp(prefix="vista-vqa-bench-"))
    cfg = SynthConfig(image_size=args.size, n_waypoints=2)
    t0 = time.perf_counter()
    write_episodes([synth_episode(100 + k, cfg) for k in range(args.episodes)], "lerobot_v30", tmp, "bench", fps=cfg.fps)
    print(f"generated {args.episodes} episodes at {args.size}x{args.size} px in {time.perf_counter() - t0:.1f} s")

    t_decode = t_dedup = 0.0
    frames_all, kept_all = [], []
    for ep in read_source(tmp / "bench"):
        t = time.perf_counter()
        frames = sample_frames(ep, args.frames, seed=0)
        t_decode += time.perf_counter() - t
        t = time.perf_counter()
        rep = dedup_frames(frames)
        t_dedup += time.perf_counter() - t
        frames_all += frames
        kept_all += rep.kept
    n, k = len(frames_all), len(kept_all)

    conv = AnalyticFisheye()
    paper_maps.cache_clear()
    t = time.perf_counter()
    for f in kept_all:
        conv.convert(f.image)
    t_cached = time.perf_counter() - t
    t = time.perf_counter()
    for f in kept_all:
        paper_maps.cache_clear()  # baseline: maps recomputed for every frame
        conv.convert(f.image)
    t_uncached = time.perf_counter() - t

    print(f"frames sampled {n}, after de-dup {k} ({n - k} removed)")
    print(f"decode     {t_decode:7.3f} s  {n / t_decode:8.1f} frames/s")
    print(f"de-dup     {t_dedup:7.3f} s  {n / t_dedup:8.1f} frames/s")
    print(f"fisheye    {t_cached:7.3f} s  {k / t_cached:8.1f} frames/s (maps cached)")
    print(f"  baseline {t_uncached:7.3f} s  {k / t_uncached:8.1f} frames/s (maps recomputed per frame): "
          f"cache speed-up {t_uncached / t_cached:.1f}x")
    total = t_decode + t_dedup + t_cached
    print(f"pipeline   {total:7.3f} s  {n / total:8.1f} sampled frames/s end to end (one core)")


if __name__ == "__main__":
    main()
