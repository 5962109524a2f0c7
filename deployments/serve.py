"""Every flow as a Prefect deployment, served from this process (``vista serve``).

- ``ingest_and_validate/nightly``: cron ``0 2 * * *`` (02:00 UTC) over the configured source; a
  nightly run scores only what is new (the catalog is incremental).
- ``rescore/on-demand``, ``select_and_export/on-demand``, ``build_umi_vqa/on-demand``: no
  schedule; started from the Prefect UI or API with parameters (a form is rendered from the
  pydantic parameter models).
- ``train_stage1/on-demand``, ``train_stage2/on-demand``, ``finetune/on-demand``: a training
  config path plus ``overrides`` (``key=value``) or a ``params`` mapping;
  ``publish_checkpoint/on-demand``: registry, name, version and the deployment's endpoints.
- ``score_controlled/on-demand``: the score-controlled experiment on the configured catalog
  (robot, N, rollouts, preset and steps on its form).

``serve`` needs a Prefect API: ``PREFECT_API_URL`` pointing at ``prefect server start`` (SQLite by
default, PostgreSQL in docker/compose.yaml). For work pools (Kubernetes, Docker, process) use
``prefect.yaml`` beside this file with ``prefect deploy --all``.
"""

from __future__ import annotations

from prefect.deployments.runner import EntrypointType

from flows.experiment import score_controlled
from flows.export import select_and_export
from flows.ingest import IngestParameters, ingest_and_validate
from flows.publish import publish_checkpoint
from flows.rescore import rescore
from flows.train import finetune, train_stage1, train_stage2
from flows.vqa import build_umi_vqa

NIGHTLY_CRON = "0 2 * * *"


def build_deployments(source: str, catalog: str, embodiments: list[str] | None = None, cron: str | None = NIGHTLY_CRON):
    """The deployments ``vista serve`` registers (every flow; defaults for the configured source and catalog)."""
    ingest = IngestParameters(source=source, catalog=catalog, **({"embodiments": embodiments} if embodiments else {}))
    # module entrypoints (flows.ingest:...): Ray workers must import the flow's module by that name
    mod = {"entrypoint_type": EntrypointType.MODULE_PATH}
    return [
        ingest_and_validate.to_deployment(name="nightly", cron=cron,
                                          parameters={"source": source, "catalog": catalog, "embodiments": ingest.embodiments},
                                          description="discover -> pre-check -> replay scores -> catalog, incremental",
                                          tags=["vista", "validation"], **mod),
        rescore.to_deployment(name="on-demand", parameters={"catalog": catalog},
                              description="new weights/curves/thresholds from raw measures, no replay", tags=["vista"], **mod),
        select_and_export.to_deployment(name="on-demand", parameters={"catalog": catalog, "out": f"{catalog.rstrip('/')}-export"},
                                        description="threshold policy -> LeRobot v3 dataset", tags=["vista", "export"], **mod),
        build_umi_vqa.to_deployment(name="on-demand", parameters={"source": source, "out": f"{catalog.rstrip('/')}-umi-vqa"},
                                    description="frames -> de-dup -> VLM annotation -> clean -> UMI-VQA shards",
                                    tags=["vista", "vqa"], **mod),
        *[f.to_deployment(name="on-demand", description=(f.description or "").strip(), tags=["vista", "train"], **mod)
          for f in (train_stage1, train_stage2, finetune)],
        publish_checkpoint.to_deployment(name="on-demand", description="mark a registry version published; notify the service",
                                         tags=["vista", "deploy"], **mod),
        score_controlled.to_deployment(name="on-demand", parameters={"catalog": catalog, "out": f"{catalog.rstrip('/')}-score-controlled"},
                                       description="low / high / random subsets by S -> train -> closed-loop rollouts -> report",
                                       tags=["vista", "experiment"], **mod),
    ]


def serve_all(source: str, catalog: str, embodiments: list[str] | None = None, cron: str | None = NIGHTLY_CRON) -> None:
    from prefect import serve

    serve(*build_deployments(source, catalog, embodiments, cron), print_starting_message=True)
