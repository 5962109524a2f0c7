"""``rescore``: new weights, g curves or collision thresholds over the catalog, from the raw
measures -- no replay. Writes a new score version; older versions stay."""

from __future__ import annotations

import uuid
from typing import Any

from prefect import flow, get_run_logger
from prefect.runtime import flow_run
from pydantic import BaseModel, Field

from tasks.validation import rescore_table, write_part
from vista_core import ingest
from vista_core.catalog.query import connect
from vista_core.catalog.store import Catalog
from vista_core.scoring.aggregate import ScoreParams


class RescoreParameters(BaseModel):
    catalog: str = Field("vista-out/catalog")
    scoring: ScoreParams = Field(default_factory=ScoreParams)


@flow(name="rescore")
def rescore(params: RescoreParameters) -> dict[str, Any]:
    run_id = str(flow_run.get_id() or uuid.uuid4())
    catalog = Catalog(params.catalog, create=False)
    con = connect(catalog)
    try:
        # one row per replay (the latest of any score version): its raw measures are what we need
        table = con.sql("""SELECT * EXCLUDE (_r) FROM (SELECT *, row_number() OVER (
                PARTITION BY content_hash, embodiment, replay_hash ORDER BY scored_at DESC) AS _r FROM scores) WHERE _r = 1""").to_arrow_table()
    finally:
        con.close()
    new = rescore_table(table, params.scoring, run_id)
    write_part(params.catalog, "scores", new, run_id)
    stats = {"run_id": run_id, "rescored": new.num_rows, "replays": 0, "score_version": ingest.score_version(params.scoring)}
    get_run_logger().info("rescore: %s", stats)
    return stats
