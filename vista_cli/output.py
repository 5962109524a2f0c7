"""What the CLI prints: standard JSON (never NaN/Infinity) and text that a name cannot forge."""

from __future__ import annotations

import json
import math
from datetime import date, datetime
from pathlib import Path
from typing import Any


def jsonable(obj: Any) -> Any:
    """``obj`` with every non-finite float as None, numpy scalars/arrays as Python values,
    paths and datetimes as strings (what ``json.dumps(..., allow_nan=False)`` accepts)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (datetime, date)):
        return obj.isoformat()
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist"):  # numpy scalars and arrays
        return jsonable(obj.tolist())
    if hasattr(obj, "model_dump"):
        return jsonable(obj.model_dump(mode="json"))
    return str(obj)


def dumps(obj: Any, indent: int | None = 1) -> str:
    """Standard JSON: non-finite numbers become ``null``."""
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False)


def clean(text: Any) -> str:
    """``text`` with control characters escaped (a newline in a file name prints as ``\\n``), so
    one record is one line of output whatever the names hold."""
    s = str(text)
    if s.isprintable():
        return s
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in s)
