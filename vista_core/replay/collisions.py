"""Self-collision distance: the minimum over an embodiment's designated pairs, per state.

Distances in metres (negative = penetration), from ``mj_geomDistance`` on the collision
geometry; pairs whose bounding spheres are farther apart than ``cutoff`` are skipped (their
distance is reported as ``cutoff``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from vista_core.embodiment import Embodiment


class CollisionMonitor:
    """Minimum distance over the self-collision pairs, with a bounding-sphere prefilter."""

    def __init__(self, emb: Embodiment, cutoff: float):
        self.m, self.pairs, self.cutoff = emb.model, np.asarray(emb.collision_pairs, dtype=int).reshape(-1, 2), cutoff
        self.a, self.b = self.pairs[:, 0], self.pairs[:, 1]
        self.rsum = emb.model.geom_rbound[self.a] + emb.model.geom_rbound[self.b]
        self.fromto = np.zeros(6)

    def __call__(self, model, data) -> tuple[float, int]:
        """(minimum distance, index into the pair list or -1 beyond the cutoff)."""
        diff = data.geom_xpos[self.a] - data.geom_xpos[self.b]
        centre = np.sqrt(np.einsum("ij,ij->i", diff, diff)) - self.rsum
        best, where = self.cutoff, -1
        for k in np.flatnonzero(centre < self.cutoff):
            dist = mujoco.mj_geomDistance(model, data, int(self.a[k]), int(self.b[k]), self.cutoff, self.fromto)
            if dist < best:
                best, where = dist, int(k)
        return best, where
