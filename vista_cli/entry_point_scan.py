"""One scan of the installed packages' entry points per ``vista`` process.

Python 3.11's ``importlib.metadata.entry_points()`` reads every installed distribution's
``entry_points.txt`` each time it is called (~270 distributions in this project's environment:
~20 ms a call). The scoring stack called it four times while importing -- pydantic (its plugins;
off the path since), MuJoCo (``mujoco.plugins``), numcodecs (its codecs) and fsspec (its file
systems) -- ~80 ms of a fresh ``vista score`` reading the same files four times. Answered from one scan, the run takes
~40 ms less (0.584 -> 0.547 s wall, median of 15 A/B pairs; the first scan costs the most).

:func:`install` makes ``importlib.metadata.entry_points`` read them once per process and answer
every later call from that one scan, with the same selection semantics (``group=``, ``name=``, ...;
no arguments gives the same ``SelectableGroups``). The CLI installs it for ``vista score`` and
``vista precheck`` only: short-lived processes, during which no package is installed, so the one scan
stays current for their whole life (not for the long-running ones, ``vista serve`` or ``deploy``,
which should see a package installed beside them as the standard library would). The library
(``vista_core``) never installs it.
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
