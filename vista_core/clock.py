"""The pipeline's clock: every stored timestamp is timezone-aware UTC."""

from __future__ import annotations

from datetime import datetime, timezone


def utcnow() -> datetime:
    """Now, in UTC (timezone-aware)."""
    return datetime.now(timezone.utc)
