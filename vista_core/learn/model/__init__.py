"""The VISTA model: PaliGemma-style backbone + flow-matching action expert (see :mod:`.vista`)."""

from vista_core.learn.model.config import ModelConfig, preset
from vista_core.learn.model.vista import VistaModel

__all__ = ["ModelConfig", "preset", "VistaModel"]
