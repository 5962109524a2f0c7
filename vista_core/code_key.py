"""A key of the code a long-lived process runs (a warm scorer, a warm Ray worker): a process keyed
by it never serves a checkout whose code has changed since it started.

Standard library only: the warm scorer's client computes it before anything else is imported.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path
from typing import Iterable

#: the checkout whose packages are keyed (the folder holding ``vista_core``)
REPO = Path(__file__).resolve().parents[1]


def code_key(roots: Iterable[str], extra: str = "", repo: Path | None = None) -> str:
    """20 hex digits: the interpreter, every ``.py`` and ``.c`` file under each of ``roots`` (folders
    of ``repo``, default this checkout) by path, size and mtime (ns), and ``extra``."""
    h = hashlib.sha256(sys.executable.encode())
    base = REPO if repo is None else Path(repo)
    for root in roots:
        for dirpath, dirnames, filenames in os.walk(base / root):
            dirnames[:] = sorted(n for n in dirnames if n != "__pycache__")
            for name in sorted(filenames):
                if name.endswith((".py", ".c")):
                    st = os.stat(os.path.join(dirpath, name))
                    h.update(f"{dirpath}/{name}:{st.st_size}:{st.st_mtime_ns};".encode())
    h.update(extra.encode())
    return h.hexdigest()[:20]
