"""Small statistics of a stream's samples, computed as NumPy does, without its heavy first call.

``np.median`` imports NumPy's masked-array module on its first call (``numpy.ma``, ~10 ms): a
short-lived ``vista score`` pays that once per process for the four medians on its path (frame
intervals, pose sample rates).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def median(values: ArrayLike) -> float:
    """The median of a sample (flattened), as ``float(np.median(values))`` gives it: the middle
    value of an odd count, the mean of the two middle values of an even count, NaN when a value is
    NaN or the sample is empty (without NumPy's warning)."""
    a = np.asarray(values, dtype=np.float64).ravel()
    n = a.size
    if n == 0 or np.isnan(a).any():
        return float("nan")
    k = n // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    part = np.partition(a, (k - 1, k))
    return float((part[k - 1] + part[k]) / 2.0)
