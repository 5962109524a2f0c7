"""The scoring curves of paper §3.3.

``g(d)`` (three regimes, non-increasing in d)::

    g(d) = 100                                        d <= d_min
         = 100 - alpha (d - d_min) / (d_max - d_min)  d_min < d <= d_max
         = beta exp(-(d - d_max) / d_scale)           d > d_max

Translation in millimetres (d_min 5, d_max 45, d_scale 100), rotation in degrees (1, 9, 20),
alpha = 40, beta = 60. With these, g is continuous at d_max (both regimes give 60); other alpha/beta
may make it discontinuous there, as in the paper. The self-collision map is linear between
``d_col_min`` (0 points) and ``d_col_max`` (100 points), distances in metres.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vista_core.settings import Settings, setting


class GCurve(Settings):
    """Parameters of g; ``d_*`` in the curve's unit (mm or deg)."""

    d_min: float = setting(ge=0)
    d_max: float
    d_scale: float = setting(gt=0)
    alpha: float = setting(40.0, ge=0, le=100)
    beta: float = setting(60.0, ge=0, le=100)

    def check(self) -> None:
        if not self.d_max > self.d_min:
            raise ValueError("d_max must exceed d_min")

    def __call__(self, d: ArrayLike) -> NDArray[np.float64]:
        d = np.asarray(d, dtype=np.float64)
        lin = 100.0 - self.alpha * (d - self.d_min) / (self.d_max - self.d_min)
        exp = self.beta * np.exp(-(d - self.d_max) / self.d_scale)
        return np.where(d <= self.d_min, 100.0, np.where(d <= self.d_max, lin, exp))


def translation_curve() -> GCurve:
    """Paper defaults for position (millimetres)."""
    return GCurve(d_min=5.0, d_max=45.0, d_scale=100.0)


def rotation_curve() -> GCurve:
    """Paper defaults for rotation (degrees)."""
    return GCurve(d_min=1.0, d_max=9.0, d_scale=20.0)


class CollisionMap(Settings):
    """s_sr from the minimum link-link distance (m): 0 at <= d_col_min, 100 at >= d_col_max."""

    d_col_min: float = setting(0.005, ge=0)
    d_col_max: float = setting(0.045)

    def check(self) -> None:
        if not self.d_col_max > self.d_col_min:
            raise ValueError("d_col_max must exceed d_col_min")

    def __call__(self, d: ArrayLike) -> NDArray[np.float64]:
        d = np.asarray(d, dtype=np.float64)
        return np.clip(100.0 * (d - self.d_col_min) / (self.d_col_max - self.d_col_min), 0.0, 100.0)
