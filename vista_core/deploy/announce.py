"""Telling a running deployment service that a checkpoint was published."""

from __future__ import annotations

import time
from typing import Any

from vista_core.deploy.protocol import KEY_MODELS, ModelPublished, encode
from vista_core.deploy.session import Credentials, open_client


def announce_model(entry: dict[str, Any], name: str, connect: list[str], creds: Credentials | None) -> ModelPublished:
    """Put a :class:`ModelPublished` for a registry ``entry`` on ``vista/models/published``."""
    msg = ModelPublished(name=name, version=int(entry["version"]), path=str(entry["path"]),
                         weights_sha256=str(entry.get("weights_sha256", "")), stage=str(entry.get("stage", "")))
    session = open_client(connect, creds)
    try:
        session.put(KEY_MODELS, encode(msg))
        time.sleep(0.2)  # let the router forward before the link closes
    finally:
        session.close()
    return msg
