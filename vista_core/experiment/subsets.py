"""The four training subsets of the score-controlled experiment, drawn from one robot's scores.

First ``n_heldout`` episodes are held out (their start states and scenes seed the rollouts; no
policy trains on them). From the rest: ``low`` = the N lowest S, ``high`` = the N highest S (ties
broken by episode id), and two random subsets ``random_a`` / ``random_b`` of N each, disjoint from
each other where the pool allows (the negative control: they differ by chance only). Every draw
comes from one seeded generator, so the same catalog and seed give the same subsets.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from vista_core.catalog.select import Selected

SUBSETS = ("low", "high", "random_a", "random_b")


@dataclass(frozen=True)
class Split:
    heldout: list[Selected]
    subsets: dict[str, list[Selected]]


class TooFewEpisodes(ValueError):
    pass


def scored_on(catalog, embodiment: str, score_version: str | None = None) -> tuple[list[Selected], str | None]:
    """Every episode that passed the pre-check with an S on ``embodiment`` (and the score version)."""
    from vista_core.catalog.select import SelectionPolicy, select

    return select(catalog, SelectionPolicy(policy="finetune", embodiment=embodiment, threshold=0.0, score_version=score_version))


def split(episodes: Sequence[Selected], n: int, n_heldout: int, seed: int) -> Split:
    """The held-out episodes and the four subsets (see the module doc); raises
    :class:`TooFewEpisodes` when there are fewer than ``2 n + n_heldout`` episodes (low and high
    must not share an episode)."""
    eps = sorted(episodes, key=lambda e: e.episode_id)
    if n < 1 or n_heldout < 1:
        raise ValueError("the subset size and the held-out count must be at least 1")
    if len(eps) < 2 * n + n_heldout:
        raise TooFewEpisodes(f"{len(eps)} scored episodes; the experiment needs at least 2 x {n} + {n_heldout} held out "
                             f"= {2 * n + n_heldout} (lower --n or --rollouts)")
    rng = np.random.default_rng([seed, 0x5C])
    order = rng.permutation(len(eps))
    heldout = [eps[i] for i in sorted(order[:n_heldout])]
    pool = [eps[i] for i in sorted(order[n_heldout:])]
    by_s = sorted(pool, key=lambda e: (e.score, e.episode_id))
    perm = rng.permutation(len(pool))
    a = perm[:n]
    b = perm[n:2 * n] if len(pool) >= 2 * n else rng.permutation(len(pool))[:n]
    return Split(heldout, {"low": by_s[:n], "high": by_s[-n:][::-1], "random_a": [pool[i] for i in sorted(a)],
                           "random_b": [pool[i] for i in sorted(b)]})
