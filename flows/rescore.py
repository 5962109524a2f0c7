"""``rescore``: new weights, g curves or collision thresholds over the catalog, from the raw
measures -- no replay. Writes a new score version; older versions stay."""

from __future__ import annotations

import uuid
from typing import Annotated, Any

from prefect import flow, get_run_logger
from prefect.runtime import flow_run
from pydantic import BaseModel, Field

from flows.forms import ScoringCurves, Weights, curves_of, score_params
from tasks.validation import rescore_table, write_part
from vista_core import ingest
from vista_core.catalog.query import latest_replays
from vista_core.catalog.store import Catalog
from vista_core.scoring.aggregate import ScoreParams


class RescoreParameters(BaseModel):
    catalog: str = Field("vista-out/catalog")
    scoring: ScoreParams = Field(default_factory=ScoreParams)


@flow(name="rescore")
def rescore(
    catalog: Annotated[str, Field(description="catalog folder or s3:// URI")] = "vista-out/catalog",
    weights: Annotated[Weights, Field(description="S = 100 (s_tc/100)^w1 (s_sr/100)^w2 (s_ef/100)^w3")] = Weights(),
    advanced: Annotated[ScoringCurves, Field(description="g curves and collision thresholds")] = ScoringCurves(),
) -> dict[str, Any]:
    """New weights, g curves or collision thresholds over the catalog's raw measures (no replay)."""
    return _rescore(RescoreParameters(catalog=catalog, scoring=score_params(weights, advanced)))


def run_rescore(params: RescoreParameters) -> dict[str, Any]:
    """Run :func:`rescore` with the settings of ``params``."""
    return rescore(catalog=params.catalog, weights=Weights.of(params.scoring.weights), advanced=curves_of(params.scoring))


def _rescore(params: RescoreParameters) -> dict[str, Any]:
    run_id = str(flow_run.get_id() or uuid.uuid4())
    table = latest_replays(Catalog(params.catalog, create=False))
    new = rescore_table(table, params.scoring, run_id)
    write_part(params.catalog, "scores", new, run_id)
    stats = {"run_id": run_id, "rescored": new.num_rows, "replays": 0, "score_version": ingest.score_version(params.scoring)}
    get_run_logger().info("rescore: %s", stats)
    return stats
