"""UMI-VQA build stages (pure: no Prefect, no Ray), each resumable through a work folder.

1. :func:`prepare_frames` (one batch of episodes): sample frames from both wrist views, remove
   near-duplicates, optionally convert perspective frames to fisheye, encode PNG, attach the
   synthetic scene truth when there is one -> ``WORK/frames/<batch>.parquet`` + ``.json`` summary.
   :func:`prepare_supplement` does the same for perspective images that come with their own QA
   (the RefSpatial-style supplement) -> ``WORK/supplement/<batch>.parquet``.
2. :func:`annotate_part` (one frames part): one reply per image x subset, from the ground-truth
   annotator or an OpenAI-compatible endpoint (ledgered) -> ``WORK/replies/<batch>.parquet``.
3. :func:`finalize` : clean every reply, write shards and the manifest.

A stage whose output file exists is skipped, so an interrupted build resumes where it stopped and
a re-run with the same configuration writes the same dataset.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import Counter
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel, Field

from vista_core import atomic
from vista_core.episode import LoadFailure
from vista_core.formats.refs import EpisodeRef, load_refs
from vista_core.synth.truth import load_truth, truth_for_frame
from vista_core.vqa.clean import RESPONSE_REASONS, CleanConfig, clean_response, holds_pixel_coordinates, normalize_text
from vista_core.vqa.dedup import REASONS as DEDUP_REASONS
from vista_core.vqa.dedup import dedup_frames
from vista_core.vqa.fisheye import DEFAULT_SIZE, DEFAULT_STRENGTH, backend_from_config
from vista_core.vqa.prompts import PROMPT_VERSION, SUBSETS, render_prompt
from vista_core.vqa.sampling import sample_frames
from vista_core.vqa.shards import write_manifest, write_shards

MANIFEST_VERSION = 1
SUPPLEMENT_SUBSET = "spatial_supplement"


class FisheyeParams(BaseModel):
    backend: Literal["analytic", "intrinsics"] = "analytic"
    strength: float = Field(DEFAULT_STRENGTH, gt=0, description="the paper's s")
    size: int = Field(DEFAULT_SIZE, ge=8, description="output side (px)")
    lens_json: str | None = Field(None, description="UMI/OpenICC fisheye calibration JSON (intrinsics backend)")
    source_hfov_deg: float = Field(90.0, gt=0, lt=180, description="horizontal FOV of the perspective source (intrinsics backend)")


class OpenAIParams(BaseModel):
    endpoint: str = "http://localhost:8000/v1"
    model: str = "Qwen/Qwen3-VL-235B-A22B-Instruct"
    api_key_env: str = Field("OPENAI_API_KEY", description="environment variable holding the API key (may be unset)")
    coords: Literal["absolute", "relative1000"] = "relative1000"
    concurrency: int = Field(16, ge=1)
    timeout_s: float = Field(120.0, gt=0)
    max_retries: int = Field(5, ge=0)
    backoff_s: float = Field(1.0, ge=0)


class VQAConfig(BaseModel):
    """Everything that decides the content of a build (hashed into the work-part names)."""

    frames_per_view: int = Field(4, ge=1, description="frames sampled per wrist view and episode")
    seed: int = 0
    max_hamming: int = Field(8, ge=0, le=64, description="near-duplicate threshold (bits of a 64-bit hash)")
    subsets: list[str] = Field(default_factory=lambda: list(SUBSETS))
    annotator: Literal["groundtruth", "openai"] = "groundtruth"
    openai: OpenAIParams = Field(default_factory=OpenAIParams)
    convert_to_fisheye: bool = Field(False, description="episode frames come from perspective cameras: convert them")
    fisheye: FisheyeParams = Field(default_factory=FisheyeParams)
    near_ratio: float = Field(0.9, gt=0, le=1, description="QA near-duplicate similarity threshold")
    max_shard_bytes: int = Field(64 << 20, ge=1 << 10)


def _key(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def frames_key(refs: list[EpisodeRef], cfg: VQAConfig) -> str:
    return _key({"refs": [(r.container, r.format, r.episode_id) for r in refs], "n": cfg.frames_per_view, "seed": cfg.seed,
                 "h": cfg.max_hamming, "conv": cfg.convert_to_fisheye, "fe": cfg.fisheye.model_dump() if cfg.convert_to_fisheye else None})


def encode_png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def decode_image(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("not a decodable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _atomic_parquet(rows: list[dict[str, Any]], path: Path, schema: pa.Schema | None = None) -> None:
    table = pa.Table.from_pylist(rows, schema=schema) if rows or schema is not None else pa.table({})
    atomic.write_parquet(path, table)


FRAME_SCHEMA = pa.schema([("image_id", pa.string()), ("episode_id", pa.string()), ("view", pa.string()), ("frame_index", pa.int64()),
                          ("t_ns", pa.int64()), ("source", pa.string()), ("format", pa.string()), ("task", pa.string()),
                          ("width", pa.int32()), ("height", pa.int32()), ("image", pa.binary()), ("sharpness", pa.float64()),
                          ("phash", pa.string()), ("converted", pa.bool_()), ("truth", pa.string())])


def prepare_frames(refs: list[EpisodeRef], cfg: VQAConfig, work: str | Path) -> dict[str, Any]:
    """Stage 1 for one batch of episodes (see module doc); returns the batch summary."""
    work = Path(work)
    key = frames_key(refs, cfg)
    part, summary_path = work / "frames" / f"{key}.parquet", work / "frames" / f"{key}.json"
    if part.exists() and summary_path.exists():
        return json.loads(summary_path.read_text())
    convert = backend_from_config(cfg.fisheye.backend, strength=cfg.fisheye.strength, size=cfg.fisheye.size,
                                  lens_json=cfg.fisheye.lens_json, source_hfov_deg=cfg.fisheye.source_hfov_deg) if cfg.convert_to_fisheye else None
    rows: list[dict[str, Any]] = []
    failures: list[dict[str, str]] = []
    removed: Counter = Counter()
    n_sampled = n_episodes = 0
    for ref, item in load_refs(refs):
        if isinstance(item, LoadFailure):
            failures.append({"episode_id": ref.episode_id, "reason": item.code, "detail": item.detail})
            continue
        n_episodes += 1
        try:
            frames = sample_frames(item, cfg.frames_per_view, cfg.seed)
        except Exception as exc:  # one broken episode never fails the batch
            failures.append({"episode_id": ref.episode_id, "reason": "undecodable_frames", "detail": f"{type(exc).__name__}: {exc}"})
            continue
        if not frames:
            failures.append({"episode_id": ref.episode_id, "reason": "no_camera_frames", "detail": "no wrist camera frames"})
            continue
        n_sampled += len(frames)
        report = dedup_frames(frames, cfg.max_hamming)
        removed.update(reason for _, reason, _ in report.removed)
        truth = load_truth(item.source, item.episode_id) if item.format != "synthetic" else None
        for f in report.kept:
            img = convert.convert(f.image) if convert else f.image
            data = encode_png(img)
            ft = None
            if truth is not None and convert is None:
                ftruth = truth_for_frame(truth, f.view, f.t_ns)
                if ftruth is not None:
                    ft = json.dumps({"objects": truth["objects"], "camera": truth["camera"],
                                     "position": ftruth.position.tolist(), "quat_xyzw": ftruth.quat_xyzw.tolist()})
            rows.append({"image_id": hashlib.sha256(data).hexdigest()[:20], "episode_id": f.episode_id, "view": f.view,
                         "frame_index": f.frame_index, "t_ns": f.t_ns, "source": f.source, "format": f.format, "task": f.task,
                         "width": int(img.shape[1]), "height": int(img.shape[0]), "image": data,
                         "sharpness": float(f.extra["sharpness"]), "phash": f.extra["phash"], "converted": convert is not None,
                         "truth": ft})
    summary = {"batch": key, "n_episodes": n_episodes, "n_frames_sampled": n_sampled, "n_frames_after_dedup": len(rows),
               "dedup_removed": {r: removed.get(r, 0) for r in DEDUP_REASONS}, "failures": failures}
    _atomic_parquet(rows, part, FRAME_SCHEMA)
    atomic.write_json(summary_path, summary)
    return summary


def load_supplement(path: str | Path) -> list[dict[str, Any]]:
    """A JSONL of perspective images with QA: ``{"image": path (relative to the file), "question": str,
    "answer": str or JSON, "source"?: str}`` per line."""
    path = Path(path)
    items = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            img = rec["image"]
            q, a = rec["question"], rec["answer"]
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{path}:{n}: expected an object with image, question, answer ({type(exc).__name__}: {exc})") from None
        items.append({"image": str((path.parent / img).resolve()), "question": q,
                      "answer": a if isinstance(a, str) else json.dumps(a), "source": rec.get("source", str(path))})
    return items


SUPPLEMENT_SCHEMA = pa.schema([("image_id", pa.string()), ("image", pa.binary()), ("width", pa.int32()), ("height", pa.int32()),
                               ("question", pa.string()), ("answer", pa.string()), ("source", pa.string()), ("image_path", pa.string())])


def prepare_supplement(items: list[dict[str, Any]], cfg: VQAConfig, work: str | Path) -> dict[str, Any]:
    """Convert the perspective images of ``items`` to fisheye (each image once)."""
    work = Path(work)
    key = _key({"items": items, "fe": cfg.fisheye.model_dump()})
    part, summary_path = work / "supplement" / f"{key}.parquet", work / "supplement" / f"{key}.json"
    if part.exists() and summary_path.exists():
        return json.loads(summary_path.read_text())
    backend = backend_from_config(cfg.fisheye.backend, strength=cfg.fisheye.strength, size=cfg.fisheye.size,
                                  lens_json=cfg.fisheye.lens_json, source_hfov_deg=cfg.fisheye.source_hfov_deg)
    converted: dict[str, tuple[str, bytes, int, int] | None] = {}
    rows, failures = [], []
    for it in items:
        p = it["image"]
        if p not in converted:
            try:
                img = backend.convert(decode_image(Path(p).read_bytes()))
                data = encode_png(img)
                converted[p] = (hashlib.sha256(data).hexdigest()[:20], data, img.shape[1], img.shape[0])
            except (OSError, ValueError) as exc:
                converted[p] = None
                failures.append({"image": p, "reason": "unreadable_image", "detail": f"{type(exc).__name__}: {exc}"})
        c = converted[p]
        if c is None:
            continue
        rows.append({"image_id": c[0], "image": c[1], "width": c[2], "height": c[3], "question": it["question"],
                     "answer": it["answer"], "source": it["source"], "image_path": p})
    summary = {"batch": key, "n_items": len(items), "n_images": sum(1 for v in converted.values() if v), "failures": failures}
    _atomic_parquet(rows, part, SUPPLEMENT_SCHEMA)
    atomic.write_json(summary_path, summary)
    return summary


REPLY_SCHEMA = pa.schema([("image_id", pa.string()), ("subset", pa.string()), ("reply", pa.string()), ("status", pa.string()),
                          ("error", pa.string())])


def make_annotator(cfg: VQAConfig, work: str | Path):
    if cfg.annotator == "groundtruth":
        from vista_core.vqa.annotate.groundtruth import GroundTruthAnnotator

        return GroundTruthAnnotator()
    from vista_core.vqa.annotate.ledger import Ledger
    from vista_core.vqa.annotate.openai import OpenAIAnnotator, OpenAIConfig

    o = cfg.openai
    return OpenAIAnnotator(OpenAIConfig(endpoint=o.endpoint, model=o.model, api_key=os.environ.get(o.api_key_env) or None, coords=o.coords,
                                        concurrency=o.concurrency, timeout_s=o.timeout_s, max_retries=o.max_retries, backoff_s=o.backoff_s),
                           Ledger(Path(work) / "ledger.sqlite"))


def annotator_identity(cfg: VQAConfig) -> tuple[str, str, str]:
    """(annotator, model, coordinate convention of its replies)."""
    if cfg.annotator == "groundtruth":
        return "groundtruth", "scene-geometry", "absolute"
    return "openai", cfg.openai.model, cfg.openai.coords


def annotate_part(frames_part: str | Path, cfg: VQAConfig, work: str | Path) -> dict[str, Any]:
    """Stage 2 for one frames part: a reply (or a failure) per image x subset."""
    work = Path(work)
    frames_part = Path(frames_part)
    name, model, coords = annotator_identity(cfg)
    key = _key({"part": frames_part.stem, "a": name, "m": model, "c": coords, "s": cfg.subsets, "v": PROMPT_VERSION})
    out = work / "replies" / f"{frames_part.stem}-{key}.parquet"
    if out.exists():
        t = pq.read_table(out, columns=["status"])
        return {"part": str(out), "replies": t.num_rows, "reused": True}
    frames = pq.read_table(frames_part).to_pylist()
    rows: list[dict[str, Any]] = []
    annotator = make_annotator(cfg, work)
    if cfg.annotator == "groundtruth":
        from vista_core.synth.truth import frame_truth_from_json

        for f in frames:
            if not f["truth"]:
                for s in cfg.subsets:
                    rows.append({"image_id": f["image_id"], "subset": s, "reply": None, "status": "no_truth",
                                 "error": "the ground-truth annotator needs a synthetic episode's scene sidecar"})
                continue
            ft = frame_truth_from_json(json.loads(f["truth"]))
            for s in cfg.subsets:
                reply = annotator.annotate(s, ft, f["task"])
                rows.append({"image_id": f["image_id"], "subset": s, "reply": reply, "status": "ok" if reply is not None else "abstained",
                             "error": None})
    else:
        from vista_core.vqa.annotate.openai import Request

        reqs = [Request(f"{i}\0{s}", render_prompt(s, f["task"], f["width"], f["height"], coords), f["image"],
                        hashlib.sha256(f["image"]).hexdigest())
                for i, f in enumerate(frames) for s in cfg.subsets]
        try:
            replies = annotator.annotate(reqs)
        finally:
            annotator.ledger.close()
        for r in replies:
            i, s = r.key_hint.split("\0")
            rows.append({"image_id": frames[int(i)]["image_id"], "subset": s, "reply": r.text,
                         "status": "ok" if r.text is not None else "request_failed", "error": r.error})
        if any(r.text is None for r in replies):
            # not cached as a finished part: the next run retries the failed requests (the ledger keeps the rest)
            out = out.with_name(out.stem + ".incomplete.parquet")
    _atomic_parquet(rows, out, REPLY_SCHEMA)
    return {"part": str(out), "replies": len(rows), "reused": False,
            "failed": sum(1 for r in rows if r["status"] == "request_failed")}


def finalize(work: str | Path, out: str | Path, cfg: VQAConfig, frame_summaries: list[dict[str, Any]],
             reply_parts: list[str], supplement_summaries: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Stage 3: clean every reply, write shards + manifest; returns the manifest."""
    work, out = Path(work), Path(out)
    name, model, coords = annotator_identity(cfg)
    frames: dict[str, dict[str, Any]] = {}
    for s in frame_summaries:
        for f in pq.read_table(work / "frames" / f"{s['batch']}.parquet").to_pylist():
            frames.setdefault(f["image_id"], f)
    replies = [r for p in reply_parts for r in pq.read_table(p).to_pylist()]
    dropped: Counter = Counter()
    subsets: Counter = Counter()
    n_parsed = 0
    n_responses = 0
    seen: dict[tuple[str, str], list] = {}
    qa_rows: dict[str, list[dict[str, Any]]] = {}
    for r in sorted(replies, key=lambda r: (r["image_id"], SUBSETS.index(r["subset"]) if r["subset"] in SUBSETS else 99)):
        f = frames.get(r["image_id"])
        if f is None:
            continue
        n_responses += 1
        if r["status"] in ("abstained", "no_truth"):
            dropped[r["status"]] += 1
            continue
        res = clean_response(r["subset"], r["reply"], f["width"], f["height"],
                             CleanConfig(coords=coords, near_ratio=cfg.near_ratio, converted=bool(f["converted"])),
                             seen.setdefault((r["image_id"], r["subset"]), []))
        dropped.update(res.dropped)
        n_parsed += res.n_parsed
        for k, qa in enumerate(res.qa):
            subsets[r["subset"]] += 1
            qa_rows.setdefault(r["image_id"], []).append(
                {"qa_id": _key([r["image_id"], r["subset"], qa["question"], qa["answer"]]), "image_id": r["image_id"], "image": f["image"],
                 "image_format": "png", "width": f["width"], "height": f["height"], "question": qa["question"], "answer": qa["answer"],
                 "subset": r["subset"], "episode_id": f["episode_id"], "frame_index": f["frame_index"], "t_ns": f["t_ns"], "view": f["view"],
                 "source": f["source"], "annotator": name, "model": model, "prompt_version": PROMPT_VERSION, "coords": "absolute",
                 "converted": bool(f["converted"])})
    sup_items = 0
    for s in supplement_summaries or []:
        sup_items += s["n_items"]
        dropped["unreadable_image"] += sum(1 for _ in s["failures"])
        for it in pq.read_table(work / "supplement" / f"{s['batch']}.parquet").to_pylist():
            n_parsed += 1
            if holds_pixel_coordinates(it["answer"]):
                dropped["pixel_coordinates"] += 1
                continue
            bucket = seen.setdefault((it["image_id"], SUPPLEMENT_SUBSET), [])
            key = (normalize_text(it["question"]), normalize_text(it["answer"]))
            if key in bucket:
                dropped["duplicate"] += 1
                continue
            bucket.append(key)
            subsets[SUPPLEMENT_SUBSET] += 1
            qa_rows.setdefault(it["image_id"], []).append(
                {"qa_id": _key([it["image_id"], SUPPLEMENT_SUBSET, it["question"], it["answer"]]), "image_id": it["image_id"], "image": it["image"],
                 "image_format": "png", "width": it["width"], "height": it["height"], "question": it["question"], "answer": it["answer"],
                 "subset": SUPPLEMENT_SUBSET, "episode_id": "", "frame_index": -1, "t_ns": -1, "view": "", "source": it["source"],
                 "annotator": "source", "model": "", "prompt_version": "", "coords": "none", "converted": True})
    rows = [row for image_id in sorted(qa_rows) for row in qa_rows[image_id]]
    shards = write_shards(rows, out, cfg.max_shard_bytes)
    dedup_removed: Counter = Counter()
    failures = []
    for s in frame_summaries:
        dedup_removed.update(s["dedup_removed"])
        failures += s["failures"]
    response_level = set(RESPONSE_REASONS) | {"abstained", "no_truth"}
    manifest = {
        "version": MANIFEST_VERSION, "prompt_version": PROMPT_VERSION, "annotator": name, "model": model, "annotator_coords": coords,
        "answer_coords": "absolute pixels of the stored image", "config": cfg.model_dump(mode="json"),
        "n_episodes": sum(s["n_episodes"] for s in frame_summaries), "episode_failures": failures,
        "n_frames_sampled": sum(s["n_frames_sampled"] for s in frame_summaries),
        "n_frames_after_dedup": sum(s["n_frames_after_dedup"] for s in frame_summaries),
        "dedup_removed": {r: dedup_removed.get(r, 0) for r in DEDUP_REASONS},
        "n_images": len(frames), "n_responses": n_responses,
        "n_responses_accepted": n_responses - sum(v for k, v in dropped.items() if k in response_level),
        "n_supplement_items": sup_items,
        "n_qa_parsed": n_parsed, "n_qa": len(rows),
        "subsets": {s: subsets.get(s, 0) for s in [*cfg.subsets, *([SUPPLEMENT_SUBSET] if supplement_summaries else [])]},
        "dropped": dict(sorted(dropped.items())),
        "dropped_units": {k: ("response" if k in response_level else "image" if k == "unreadable_image" else "qa_pair") for k in sorted(dropped)},
        "shards": [str(out / s["path"]) for s in shards], "shard_details": shards,
    }
    write_manifest(out, manifest)
    return manifest
