"""Tasks of the ``build_umi_vqa`` flow: thin wrappers over :mod:`vista_core.vqa.build`."""

from __future__ import annotations

from typing import Any

from prefect import task
from prefect.cache_policies import NO_CACHE

from vista_core import ingest
from vista_core.vqa import build


@task(name="vqa-prepare-frames", cache_policy=NO_CACHE, retries=2, retry_delay_seconds=2)
def prepare_frames(refs: list[ingest.EpisodeRef], cfg: build.VQAConfig, work: str) -> dict[str, Any]:
    """Decode, de-duplicate (and convert) one batch of episodes' frames."""
    return build.prepare_frames(refs, cfg, work)


@task(name="vqa-prepare-supplement", cache_policy=NO_CACHE, retries=2, retry_delay_seconds=2)
def prepare_supplement(items: list[dict[str, Any]], cfg: build.VQAConfig, work: str) -> dict[str, Any]:
    return build.prepare_supplement(items, cfg, work)


@task(name="vqa-annotate", cache_policy=NO_CACHE, retries=2, retry_delay_seconds=5)
def annotate(parts: list[str], cfg: build.VQAConfig, work: str) -> list[dict[str, Any]]:
    """Annotate frames parts one after another (an endpoint's concurrency limit holds per task)."""
    return [build.annotate_part(p, cfg, work) for p in parts]


@task(name="vqa-finalize", cache_policy=NO_CACHE)
def finalize(work: str, out: str, cfg: build.VQAConfig, frame_summaries: list[dict[str, Any]], reply_parts: list[str],
             supplement_summaries: list[dict[str, Any]]) -> dict[str, Any]:
    return build.finalize(work, out, cfg, frame_summaries, reply_parts, supplement_summaries)
