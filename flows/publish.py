"""``publish_checkpoint``: mark a registry version as published and tell the deployment service.

The registry's index records the published version (``REGISTRY/<name>/registry.json``); when
``connect`` endpoints are given, a ``vista.model_published`` message goes to the running
service (``vista/models/published``), whose satellites load the new weights and switch every
robot to the new model version without stopping the control loop.
"""

from __future__ import annotations

from typing import Any

from prefect import flow, get_run_logger

from tasks.train import notify_deployment, publish_version


@flow(name="publish_checkpoint")
def publish_checkpoint(registry: str, name: str, version: int | None = None, connect: list[str] | None = None,
                       user: str | None = "host", password: str | None = None) -> dict[str, Any]:
    """Publish ``name`` version ``version`` (default: the newest) of ``registry``."""
    entry = publish_version(registry, name, version)
    out = {"name": name, "version": entry["version"], "path": entry["path"], "stage": entry.get("stage"), "announced": False}
    if connect:
        out.update(notify_deployment(entry, name, connect, user if password else None, password))
    get_run_logger().info("published %s v%d (%s)%s", name, entry["version"], entry["path"],
                          " and announced it to the deployment service" if out["announced"] else "")
    return out
