"""UMI-VQA: fisheye-native VQA from episode frames (paper §3.2, App. B).

sampling (frames of both wrist views) -> dedup (perceptual hash) -> fisheye (perspective sources)
-> prompts (five subsets) -> annotate (OpenAI-compatible VLM or scene ground truth) -> clean
(schema, limits, duplicates) -> shards (Parquet + manifest); :mod:`build` chains the stages.
"""
