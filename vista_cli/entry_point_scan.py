"""One scan of the installed packages' entry points per ``vista`` process.

Python 3.11's ``importlib.metadata.entry_points()`` reads every installed distribution's
``entry_points.txt`` each time it is called (~270 distributions in this project's environment:
~20 ms a call). The scoring stack calls it four times while importing -- pydantic (its plugins),
MuJoCo (``mujoco.plugins``), numcodecs (its codecs) and fsspec (its file systems) -- so a fresh
``vista score`` spent ~80 ms, a sixth of its fixed cost, reading the same files four times.

:func:`install` makes ``importlib.metadata.entry_points`` read them once per process and answer
every later call from that one scan, with the same selection semantics (``group=``, ``name=``, ...;
no arguments gives the same ``SelectableGroups``). A command-line process is short-lived and
installs no packages while it runs, so the one scan is current for its whole life. The library
(``vista_core``) never installs it; only the CLI's entry point does.
"""

from __future__ import annotations

import importlib.metadata as metadata
from typing import Any, Callable

_original: Callable[..., Any] | None = None


def install() -> None:
    """Answer ``importlib.metadata.entry_points(**params)`` from one scan (idempotent)."""
    global _original
    if _original is not None:
        return
    original = metadata.entry_points
    scanned: list[Any] = []

    def entry_points(**params: Any) -> Any:
        if not scanned:
            scanned.append(original())  # every group, as SelectableGroups
        return scanned[0].select(**params)

    entry_points.__doc__ = original.__doc__
    entry_points.__wrapped__ = original  # type: ignore[attr-defined]
    _original = original
    metadata.entry_points = entry_points


def uninstall() -> None:
    """Restore the standard library's ``entry_points`` (tests)."""
    global _original
    if _original is not None:
        metadata.entry_points = _original
        _original = None
