"""Threshold policies that pick episodes from the catalog.

- ``pretrain``: lenient, cross-embodiment -- keep episodes whose S_cross (mean S over the scored
  embodiments) is at least ``threshold`` (default 40), so broadly feasible motions stay in.
- ``finetune``: strict, one robot -- keep episodes whose S on ``embodiment`` is at least
  ``threshold`` (default 80).
Both use one score version (default: the most recent one written). ``score`` says which score
is thresholded: ``S`` (the placement asked for at ingest), ``S_home`` (the paper's rule),
``S_placed`` (the searched placement) or ``S_retimed`` (after retiming; an export with ``retime``
then writes the slowed episodes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from vista_core.catalog.query import using
from vista_core.catalog.store import Catalog


class SelectionPolicy(BaseModel):
    model_config = ConfigDict(allow_inf_nan=False)

    policy: Literal["pretrain", "finetune"] = "pretrain"
    score: Literal["S", "S_home", "S_placed", "S_retimed"] = Field(
        "S", description="which score is thresholded: S (the placement asked for at ingest), S_home (the paper's rule), "
                         "S_placed (the searched placement) or S_retimed (after retiming)")

    threshold: float | None = Field(None, ge=0, le=100, description="default 40 (pretrain) / 80 (finetune)")
    embodiment: str | None = Field(None, description="the target robot (finetune)")
    score_version: str | None = Field(None, description="default: the latest")

    @model_validator(mode="after")
    def _target(self) -> "SelectionPolicy":
        if self.policy == "finetune" and not self.embodiment:
            raise ValueError("a finetune selection needs the target embodiment")
        return self

    @property
    def effective_threshold(self) -> float:
        return self.threshold if self.threshold is not None else (40.0 if self.policy == "pretrain" else 80.0)


@dataclass(frozen=True)
class Selected:
    episode_id: str
    content_hash: str
    source: str
    format: str
    score: float
    read_options: str | None = None  # JSON of the reader settings the episode was ingested with
    retime_factor: float | None = None  # the slow-down that makes it executable (pretrain: the largest over robots)


def latest_score_version(catalog: Catalog) -> str | None:
    """The score version of the catalog's newest score row (None without scores)."""
    return using(catalog, latest_score_version_in)


def latest_score_version_in(con) -> str | None:
    """:func:`latest_score_version` on an open connection with the catalog's views."""
    row = con.execute("SELECT score_version FROM scores ORDER BY scored_at DESC LIMIT 1").fetchone()
    return row[0] if row else None


class UnknownSelection(ValueError):
    """A selection naming a robot or score version the catalog has no scores for."""


def check_policy(catalog: Catalog, policy: SelectionPolicy) -> str | None:
    """The score version ``policy`` selects from (None: the catalog has no scores yet); raises
    :class:`UnknownSelection`, naming what the catalog has, for a robot or score version it lacks."""
    def scored(con):
        rows = con.execute("SELECT score_version, embodiment, max(scored_at) FROM scores GROUP BY 1, 2").fetchall()
        return rows, latest_score_version_in(con)

    rows, latest = using(catalog, scored)
    if not rows:
        return None
    versions = sorted({r[0] for r in rows})
    sv = policy.score_version or latest
    if sv not in versions:
        raise UnknownSelection(f"score version {policy.score_version!r} is not in this catalog (versions: {', '.join(versions)}; "
                               f"latest {latest})")
    robots = sorted({r[1] for r in rows if r[0] == sv})
    if policy.embodiment is not None and policy.embodiment not in robots:
        raise UnknownSelection(f"embodiment {policy.embodiment!r} has no scores of version {sv} in this catalog "
                               f"(scored: {', '.join(robots)})")
    return sv


def select(catalog: Catalog, policy: SelectionPolicy) -> tuple[list[Selected], str | None]:
    """Episodes passing the policy (sorted by id) and the score version used; raises
    :class:`UnknownSelection` for a robot or score version the catalog has no scores for."""
    sv = check_policy(catalog, policy)
    if sv is None:
        return [], None
    col = f's."{policy.score}"'
    if policy.policy == "pretrain":  # S_cross: the mean over the embodiments scored, each with a score
        sql = f"""SELECT e.episode_id, e.content_hash, e.source, e.format, avg({col}), e.read_options, max(s.retime_factor)
                  FROM scores s JOIN episodes e USING (content_hash) WHERE s.score_version = ? AND e.precheck_passed
                  GROUP BY e.episode_id, e.content_hash, e.source, e.format, e.read_options
                  HAVING count({col}) = count(*) AND avg({col}) >= ? ORDER BY e.episode_id"""
        args = [sv, policy.effective_threshold]
    else:
        sql = f"""SELECT e.episode_id, e.content_hash, e.source, e.format, {col}, e.read_options, s.retime_factor FROM scores s
                  JOIN episodes e USING (content_hash) WHERE s.score_version = ? AND s.embodiment = ? AND e.precheck_passed
                  AND {col} >= ? ORDER BY e.episode_id"""
        args = [sv, policy.embodiment, policy.effective_threshold]
    rows = using(catalog, lambda con: con.execute(sql, args).fetchall())
    return [Selected(*r) for r in rows], sv
