"""``select_and_export``: a threshold policy over the catalog -> a LeRobot v3.0 dataset, with the
selection recorded in the dataset (``meta/vista_selection.json``) and in the catalog."""

from __future__ import annotations

import uuid
from typing import Any

from prefect import flow, get_run_logger
from prefect.runtime import flow_run
from pydantic import BaseModel, Field

from flows.params import arguments, takes
from tasks.validation import export_lerobot, select_episodes, write_part
from vista_core.catalog.select import SelectionPolicy
from vista_core.catalog.store import Catalog
from vista_core.clock import utcnow


class ExportParameters(BaseModel):
    """Every setting of one export: the flow's form, what the CLI builds, what the body reads."""

    out: str = Field(description="new folder for the LeRobot v3 dataset")
    catalog: str = Field("vista-out/catalog", description="catalog folder or s3:// URI")
    selection: SelectionPolicy = Field(default_factory=SelectionPolicy, description=(
        "threshold policy: pretrain S >= 40 on every robot, finetune S >= 80 on one"))
    fps: int = Field(30, gt=0, description="frame rate of the exported dataset (Hz)")
    retime: bool = Field(False, description="write each episode slowed by its retime factor (needs an ingest with retime)")


@flow(name="select_and_export")
@takes(ExportParameters)
def select_and_export(params: ExportParameters) -> dict[str, Any]:
    """Select episodes by a threshold policy and export them as a LeRobot v3 dataset."""
    return _export(params)


def run_export(params: ExportParameters) -> dict[str, Any]:
    """Run :func:`select_and_export` with ``params``."""
    return select_and_export(**arguments(params))


def _export(params: ExportParameters) -> dict[str, Any]:
    run_id = str(flow_run.get_id() or uuid.uuid4())
    Catalog(params.catalog, create=False).check_writable(("selections",))  # before the dataset is written
    selected, sv = select_episodes(params.catalog, params.selection)
    pol = params.selection
    record = {"selection_id": run_id, "policy": pol.policy, "threshold": pol.effective_threshold,
              "embodiment": pol.embodiment, "score_version": sv, "catalog": params.catalog,
              "score": pol.score,
              "episodes": [{"episode_id": s.episode_id, "content_hash": s.content_hash, "score": s.score,
                            "retime_factor": s.retime_factor if params.retime else None} for s in selected]}
    stats = {"run_id": run_id, "selected": len(selected), "exported": 0, "skipped": {}, "score_version": sv, "dataset": None,
             "datasets": {}}
    if selected:
        out = export_lerobot(selected, params.out, params.fps, {**record, "retimed": params.retime}, params.retime)
        stats.update(dataset=out["dataset"], datasets=out["datasets"], exported=len(out["written"]), skipped=out["skipped"])
        done = set(out["written"])
        write_part(params.catalog, "selections", [
            {"selection_id": run_id, "policy": pol.policy, "threshold": pol.effective_threshold, "embodiment": pol.embodiment,
             "score_version": sv, "episode_id": s.episode_id, "content_hash": s.content_hash, "score": s.score,
             "dataset": out["written"][s.episode_id], "run_id": run_id, "selected_at": utcnow()} for s in selected if s.episode_id in done], run_id)
        for eid, why in out["skipped"].items():
            get_run_logger().warning("export skipped %s: %s", eid, why)
    get_run_logger().info("export: %s", stats)
    return stats
