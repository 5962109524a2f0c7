"""Quantile normalization, delta actions and padding to a fixed dimension.

Normalized units: ``z = 2 (x - q01) / (q99 - q01) - 1``, so the 1st..99th percentile of each
dimension maps onto [-1, 1] (values outside are kept, not clipped). Dimensions whose spread is
below ``eps`` map to 0 and back to ``q01``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class QuantileStats:
    """Per-dimension 1st / 99th percentiles (same units as the data)."""

    q01: np.ndarray
    q99: np.ndarray
    eps: float = 1e-6

    @staticmethod
    def fit(x: np.ndarray) -> "QuantileStats":
        """Stats over the rows of ``x`` (..., D), all leading axes pooled."""
        flat = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])
        if flat.shape[0] == 0:
            raise ValueError("no samples to fit normalization statistics on")
        return QuantileStats(np.quantile(flat, 0.01, axis=0), np.quantile(flat, 0.99, axis=0))

    @property
    def dim(self) -> int:
        return int(self.q01.shape[0])

    def _span(self) -> np.ndarray:
        span = self.q99 - self.q01
        return np.where(span < self.eps, np.inf, span)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        span = self._span()
        z = 2.0 * (np.asarray(x, dtype=np.float64) - self.q01) / span - 1.0
        return np.where(np.isinf(span), 0.0, z)

    def denormalize(self, z: np.ndarray) -> np.ndarray:
        span = self._span()
        x = (np.asarray(z, dtype=np.float64) + 1.0) * 0.5 * np.where(np.isinf(span), 0.0, span) + self.q01
        return np.where(np.isinf(span), self.q01, x)

    def to_json(self) -> dict[str, Any]:
        return {"q01": self.q01.tolist(), "q99": self.q99.tolist(), "eps": self.eps}

    @staticmethod
    def from_json(d: dict[str, Any]) -> "QuantileStats":
        return QuantileStats(np.asarray(d["q01"], dtype=np.float64), np.asarray(d["q99"], dtype=np.float64), float(d.get("eps", 1e-6)))


def to_delta(actions: np.ndarray, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Absolute action chunk (..., H, D) -> delta: ``a - s`` on dims where ``mask`` is true
    (pose dims, relative to the chunk-start state ``s`` (..., D)); other dims (gripper) unchanged."""
    a = np.asarray(actions, dtype=np.float64)
    s = np.asarray(state, dtype=np.float64)[..., None, :]
    return np.where(mask, a - s, a)


def to_absolute(delta: np.ndarray, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_delta`: ``d + s`` on masked dims."""
    d = np.asarray(delta, dtype=np.float64)
    s = np.asarray(state, dtype=np.float64)[..., None, :]
    return np.where(mask, d + s, d)


def delta_mask_from_names(names: list[str]) -> np.ndarray:
    """Pose dims are delta, anything named ``*gripper*`` stays absolute."""
    return np.array(["gripper" not in n for n in names], dtype=bool)


def pad_to(x: np.ndarray, dim: int) -> np.ndarray:
    """Zero-pad the last axis to ``dim`` (error if it is already longer)."""
    x = np.asarray(x)
    if x.shape[-1] > dim:
        raise ValueError(f"dimension {x.shape[-1]} exceeds the model's padded dimension {dim}")
    pad = [(0, 0)] * (x.ndim - 1) + [(0, dim - x.shape[-1])]
    return np.pad(x, pad)


def discretize(z: np.ndarray, bins: int = 256) -> np.ndarray:
    """Normalized values in [-1, 1] (clipped) -> integer bins 0..bins-1 (the prompt's ``State:``)."""
    z = np.clip(np.asarray(z, dtype=np.float64), -1.0, 1.0)
    return np.minimum(((z + 1.0) * 0.5 * bins).astype(np.int64), bins - 1)
