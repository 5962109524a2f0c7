"""Progress bars for people at a terminal (tqdm on stderr, with rate and ETA); silent otherwise.

``VISTA_PROGRESS=0`` turns them off, ``VISTA_PROGRESS=1`` forces them (e.g. under a pager).
"""

from __future__ import annotations

import os
import sys
from typing import Iterable, TypeVar

T = TypeVar("T")


def wanted() -> bool:
    """True when stderr is a terminal (or ``VISTA_PROGRESS=1``), and not ``VISTA_PROGRESS=0``."""
    flag = os.environ.get("VISTA_PROGRESS", "")
    if flag in ("0", "1"):
        return flag == "1"
    return sys.stderr.isatty()


def progress(iterable: Iterable[T], total: int | None = None, desc: str = "", unit: str = "it",
             initial: int = 0) -> Iterable[T]:
    """``iterable`` wrapped in a progress bar when :func:`wanted`, else itself."""
    if not wanted():
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, initial=initial, file=sys.stderr, leave=False,
                dynamic_ncols=True)
