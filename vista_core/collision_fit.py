"""Primitive collision geometry from link meshes: STL reading, box and capsule fits, coverage.

All coordinates are in the link frame (m). A capsule is ``(a, b, r)``: the segment a-b dilated by
radius r. A box is ``(centre, half_extents, R)`` with R the box axes as columns in the link frame.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from numpy.typing import NDArray


def read_stl(path: str | Path) -> NDArray[np.float64]:
    """Unique vertices ``(N, 3)`` of an ASCII or binary STL file (units as stored)."""
    raw = Path(path).read_bytes()
    if raw[:5] == b"solid" and b"facet" in raw[:512]:
        verts = [[float(v) for v in line.split()[1:4]] for line in raw.decode(errors="ignore").splitlines()
                 if line.strip().startswith("vertex")]
        v = np.asarray(verts, dtype=np.float64)
    else:
        (n,) = struct.unpack("<I", raw[80:84])
        rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
        v = np.frombuffer(raw[84:84 + 50 * n], dtype=rec)["v"].reshape(-1, 3).astype(np.float64)
    return np.unique(np.round(v, 7), axis=0)


def fit_box(points: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
    """Smallest box over the principal axes and the link axes (whichever is smaller in volume)."""
    p = np.asarray(points, dtype=np.float64)
    best = None
    cands = [np.eye(3)]
    _, _, vt = np.linalg.svd(p - p.mean(0), full_matrices=False)
    cands.append(vt.T * np.sign(np.linalg.det(vt.T)))
    for R in cands:
        local = p @ R
        lo, hi = local.min(0), local.max(0)
        vol = float(np.prod(hi - lo))
        if best is None or vol < best[0] * 0.999:  # keep the link axes unless clearly worse
            best = (vol, R @ ((lo + hi) / 2), (hi - lo) / 2, R)
    return best[1], best[2], best[3]


def segment_distance(points: NDArray, a: NDArray, b: NDArray) -> NDArray:
    """Distance of each point to the segment a-b."""
    ab = np.asarray(b, float) - np.asarray(a, float)
    L2 = float(ab @ ab)
    t = np.zeros(len(points)) if L2 == 0 else np.clip((points - a) @ ab / L2, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def fit_capsule(points: NDArray[np.float64], quantile: float = 1.0) -> tuple[NDArray, NDArray, float]:
    """A capsule along the principal axis covering the points (radius at ``quantile`` of distances).

    The segment spans the points' extent along the axis shortened by the radius at each end, so
    the rounded caps, not the segment, reach the extremes.
    """
    p = np.asarray(points, dtype=np.float64)
    c = p.mean(0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    axis = vt[0]
    s = (p - c) @ axis
    radial = np.linalg.norm((p - c) - np.outer(s, axis), axis=1)
    r = float(np.quantile(radial, quantile))
    lo, hi = s.min() + r, s.max() - r
    if lo > hi:
        lo = hi = (s.min() + s.max()) / 2
    a, b = c + lo * axis, c + hi * axis
    r = float(np.quantile(segment_distance(p, a, b), quantile))
    return a, b, r


def outside_distance(points: NDArray, geoms: list[dict]) -> NDArray:
    """How far (m) each point lies outside the union of primitive geoms (0 inside).

    ``geoms``: dicts ``{"type": "capsule", "a", "b", "r"}``, ``{"type": "box", "center", "half", "R"}``
    or ``{"type": "sphere", "center", "r"}``, in the points' frame.
    """
    p = np.asarray(points, dtype=np.float64)
    best = np.full(len(p), np.inf)
    for g in geoms:
        if g["type"] == "capsule":
            d = segment_distance(p, np.asarray(g["a"]), np.asarray(g["b"])) - g["r"]
        elif g["type"] == "sphere":
            d = np.linalg.norm(p - np.asarray(g["center"]), axis=1) - g["r"]
        elif g["type"] == "box":
            local = (p - np.asarray(g["center"])) @ np.asarray(g["R"])
            q = np.abs(local) - np.asarray(g["half"])
            d = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
        else:
            raise ValueError(f"unsupported geom type {g['type']}")
        best = np.minimum(best, d)
    return np.maximum(best, 0.0)
