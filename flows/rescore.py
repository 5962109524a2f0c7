"""``rescore``: new weights, g curves or collision thresholds over the catalog, from the raw
measures -- no replay. Writes a new score version; older versions stay."""

from __future__ import annotations

import uuid
from typing import Any

from prefect import flow, get_run_logger
from prefect.runtime import flow_run
from pydantic import BaseModel, Field

from flows.forms import ScoringCurves, Weights, score_params
from flows.params import arguments, takes
from tasks.validation import rescore_table, write_part
from vista_core import ingest
from vista_core.catalog.query import latest_replays
from vista_core.catalog.store import Catalog
from vista_core.scoring.aggregate import ScoreParams


class RescoreParameters(BaseModel):
    """Every setting of one re-scoring: the flow's form, what the CLI builds, what the body reads."""

    catalog: str = Field("vista-out/catalog", description="catalog folder or s3:// URI")
    weights: Weights = Field(default_factory=Weights, description="S = 100 (s_tc/100)^w1 (s_sr/100)^w2 (s_ef/100)^w3")
    advanced: ScoringCurves = Field(default_factory=ScoringCurves, description="g curves and collision thresholds")

    @property
    def scoring(self) -> ScoreParams:
        """What maps raw measures to scores."""
        return score_params(self.weights, self.advanced)


@flow(name="rescore")
@takes(RescoreParameters)
def rescore(params: RescoreParameters) -> dict[str, Any]:
    """New weights, g curves or collision thresholds over the catalog's raw measures (no replay)."""
    return _rescore(params)


def run_rescore(params: RescoreParameters) -> dict[str, Any]:
    """Run :func:`rescore` with ``params``."""
    return rescore(**arguments(params))


def _rescore(params: RescoreParameters) -> dict[str, Any]:
    run_id = str(flow_run.get_id() or uuid.uuid4())
    catalog = Catalog(params.catalog, create=False)
    catalog.check_writable(("scores",))  # before any work
    table = latest_replays(catalog)
    new = rescore_table(table, params.scoring, run_id)
    write_part(params.catalog, "scores", new, run_id)
    stats = {"run_id": run_id, "rescored": new.num_rows, "replays": 0, "score_version": ingest.score_version(params.scoring)}
    get_run_logger().info("rescore: %s", stats)
    return stats
