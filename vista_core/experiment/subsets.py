"""The four training subsets of the score-controlled experiment, drawn from one robot's scores.

First ``n_heldout`` episodes are held out (their start states and scenes seed the rollouts; no
policy trains on them). From the rest: ``low`` = the N lowest S, ``high`` = the N highest S (ties
broken by episode id), and two random subsets ``random_a`` / ``random_b`` of N each, disjoint from
each other where the pool allows (the negative control: they differ by chance only).

Replicates: every subset is trained ``replicates`` times (replicate r from initial weights drawn
from its own seed, the same for all four subsets). ``low`` and ``high`` are the same episodes in
every replicate; ``random_a`` and ``random_b`` are drawn afresh for each, so the spread between
replicates holds what the control is about: another random training set, another training run.
Replicate 0's random draws are those of a single-replicate split. Every draw is seeded, so the
same catalog and seed give the same subsets.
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
    #: per subset, its training set in each replicate
    draws: dict[str, list[list[Selected]]]

    @property
    def subsets(self) -> dict[str, list[Selected]]:
        """Each subset's training set in replicate 0."""
        return {k: v[0] for k, v in self.draws.items()}

    @property
    def replicates(self) -> int:
        return len(self.draws["low"])


class ExperimentInputError(ValueError):
    """The catalog cannot hold this experiment (a user's input, said in one line)."""


class TooFewEpisodes(ExperimentInputError):
    pass


def scored_on(catalog, embodiment: str, score_version: str | None = None) -> tuple[list[Selected], str | None]:
    """Every episode that passed the pre-check with an S on ``embodiment`` (and the score version)."""
    from vista_core.catalog.select import SelectionPolicy, select

    return select(catalog, SelectionPolicy(policy="finetune", embodiment=embodiment, threshold=0.0, score_version=score_version))


def require_single_arm(catalog, episodes: Sequence[Selected]) -> None:
    """Raise :class:`ExperimentInputError` naming the first of ``episodes`` the catalog records with
    other than one arm (the rollouts drive one arm; one export holds one arm layout)."""
    from vista_core.catalog.query import using

    hashes = {e.content_hash: e.episode_id for e in episodes}
    rows = using(catalog, lambda con: con.execute(
        "SELECT content_hash, len(arms) FROM episodes WHERE len(arms) <> 1").fetchall())
    bad = sorted((hashes[h], n) for h, n in rows if h in hashes)
    if bad:
        eid, n = bad[0]
        raise ExperimentInputError(f"{eid}: the experiment runs single-arm demonstrations, this one has {n} arms "
                                   f"({len(bad)} of the {len(episodes)} scored episodes have more than one)")


def split(episodes: Sequence[Selected], n: int, n_heldout: int, seed: int, replicates: int = 1) -> Split:
    """The held-out episodes and the four subsets in each replicate (see the module doc); raises
    :class:`TooFewEpisodes` when there are fewer than ``2 n + n_heldout`` episodes (low and high
    must not share an episode)."""
    eps = sorted(episodes, key=lambda e: e.episode_id)
    if n < 1 or n_heldout < 1 or replicates < 1:
        raise ValueError("the subset size, the held-out count and the replicates must be at least 1")
    if len(eps) < 2 * n + n_heldout:
        raise TooFewEpisodes(f"{len(eps)} scored episodes; the experiment needs at least 2 x {n} + {n_heldout} held out "
                             f"= {2 * n + n_heldout} (lower --n or --rollouts)")
    rng = np.random.default_rng([seed, 0x5C])
    order = rng.permutation(len(eps))
    heldout = [eps[i] for i in sorted(order[:n_heldout])]
    pool = [eps[i] for i in sorted(order[n_heldout:])]
    by_s = sorted(pool, key=lambda e: (e.score, e.episode_id))
    low, high = by_s[:n], by_s[-n:][::-1]
    draws: dict[str, list[list[Selected]]] = {"low": [], "high": [], "random_a": [], "random_b": []}
    for r in range(replicates):
        g = rng if r == 0 else np.random.default_rng([seed, 0x5C, r])
        perm = g.permutation(len(pool))
        a = perm[:n]
        b = perm[n:2 * n] if len(pool) >= 2 * n else g.permutation(len(pool))[:n]
        draws["low"].append(low)
        draws["high"].append(high)
        draws["random_a"].append([pool[i] for i in sorted(a)])
        draws["random_b"].append([pool[i] for i in sorted(b)])
    return Split(heldout, draws)
