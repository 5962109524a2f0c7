"""Robot assets: ``robots/<name>/model.xml`` + ``embodiment.yaml``, and :func:`load`.

``load("rm75")`` resolves a shipped robot by name; ``load("/path/to/folder")`` loads a user's
robot folder (an MJCF or URDF plus an ``embodiment.yaml``) -- no code change needed.
"""

from __future__ import annotations

from pathlib import Path

from vista_core.embodiment import SPEC_FILE, Embodiment, EmbodimentError, load_embodiment

ROBOTS_DIR = Path(__file__).resolve().parent


def available() -> list[str]:
    """Names of the shipped robots."""
    return sorted(p.parent.name for p in ROBOTS_DIR.glob(f"*/{SPEC_FILE}"))


def resolve(name_or_path: str | Path) -> Path:
    """Folder of a shipped robot name, or the given folder."""
    p = Path(name_or_path)
    if p.is_dir():
        return p
    if (ROBOTS_DIR / str(name_or_path) / SPEC_FILE).is_file():
        return ROBOTS_DIR / str(name_or_path)
    raise EmbodimentError(f"unknown robot '{name_or_path}': not a folder and not one of {', '.join(available())}")


def load(name_or_path: str | Path) -> Embodiment:
    """A ready :class:`~vista_core.embodiment.Embodiment` (compiled model, arms, limits, pairs)."""
    return load_embodiment(resolve(name_or_path))


__all__ = ["available", "load", "resolve", "Embodiment", "EmbodimentError"]
