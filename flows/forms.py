"""Parameter groups as the Prefect UI shows them: a few key settings at the top of a flow's form,
reader, compute and expert replay settings grouped apart (each a pydantic model: one folded
section of the form, with titles, units and descriptions).

Each flow takes top-level typed parameters, so ``prefect deployment run FLOW/DEPLOYMENT --param
source=DIR`` works, and the form is built from these models.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from vista_core.precheck import PrecheckConfig
from vista_core.replay.engine import ReplayParams
from vista_core.replay.placement import PlacementParams, RetimeParams
from vista_core.replay.verdict import VerdictParams
from vista_core.scoring.aggregate import ScoreParams
from vista_core.scoring.curves import CollisionMap, GCurve, rotation_curve, translation_curve


def installed_robots() -> list[str]:
    """The robot names the form offers (``$VISTA_ROBOTS_PATH``, then the shipped ones)."""
    try:
        import robots

        return robots.available()
    except Exception:  # a form without a robot list is still usable (free text)
        return []


def robot_list(default: list[str]) -> Any:
    """``list[str]`` whose form is a multi-select of the installed robots (a robot folder path is
    still accepted when the flow is called from code or the CLI)."""
    names = installed_robots()
    extra = {"items": {"type": "string", "enum": names}} if names else {}
    return Annotated[list[str], Field(min_length=1, json_schema_extra=extra,
                                      description="target robots to replay on (installed: " + ", ".join(names) + ")")]


class Weights(BaseModel):
    """The exponents of S = 100 (s_tc/100)^w1 (s_sr/100)^w2 (s_ef/100)^w3; each >= 0, sum 3."""

    model_config = ConfigDict(allow_inf_nan=False)

    continuity: float = Field(1.0, ge=0, title="w1: continuity (s_tc)", description="weight of temporal continuity")
    self_collision: float = Field(1.0, ge=0, title="w2: self-collision (s_sr)", description="weight of self-collision risk")
    fidelity: float = Field(1.0, ge=0, title="w3: execution fidelity (s_ef)", description="weight of tracking fidelity")

    @model_validator(mode="after")
    def _rule(self) -> "Weights":
        ScoreParams(weights=self.as_tuple())  # the scores' own rule on the weights (ValueError)
        return self

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.continuity, self.self_collision, self.fidelity)

    @classmethod
    def of(cls, w: tuple[float, float, float]) -> "Weights":
        return cls(continuity=w[0], self_collision=w[1], fidelity=w[2])


class ReaderSettings(BaseModel):
    """How raw files are read (defaults: auto-detected)."""

    format: str | None = Field(None, title="format", description="force a reader (see `vista formats`); default: auto-detect")
    fps: float | None = Field(None, gt=0, title="sample rate (Hz)", description="for files that store no timestamps")
    state_layout: str | None = Field(None, title="LeRobot state layout",
                                     description="observation.state layout; default: from the feature names, else its width")


class ComputeSettings(BaseModel):
    """Where and how the work runs."""

    runner: Literal["auto", "ray", "local"] = Field("auto", title="task runner", description=(
        "auto: in this process for a source of at most 8 episodes when no Ray address or CPU count is given "
        "(starting Ray costs ~15 s), else Ray; ray: always Ray; local: always in this process, one task at a time"))
    batch_size: int | None = Field(None, ge=1, title="episodes per Ray task", description=(
        "default: large tasks first (about 4 per worker CPU, at most 200 episodes each), then ever smaller "
        "ones so the workers finish together"))
    ray_address: str = Field("", title="Ray cluster address", description="empty: start a local Ray")
    ray_num_cpus: int | None = Field(None, ge=1, title="local Ray CPUs", description="default: all")
    lock_wait_s: float = Field(3600.0, ge=0, title="catalog lock wait (s)",
                               description="how long to wait for another run writing the same catalog")


class ScoringCurves(BaseModel):
    """The g curves and collision thresholds that map raw measures to scores (the paper's)."""

    model_config = ConfigDict(allow_inf_nan=False)

    pos_curve: GCurve = Field(default_factory=translation_curve, title="translation curve g_t (m -> score)",
                              description="piecewise-linear: error in metres to a 0-100 score")
    rot_curve: GCurve = Field(default_factory=rotation_curve, title="rotation curve g_r (deg -> score)",
                              description="piecewise-linear: error in degrees to a 0-100 score")
    collision: CollisionMap = Field(default_factory=CollisionMap, title="self-collision thresholds (m)")


class AdvancedSettings(BaseModel):
    """Expert settings: scoring curves, pre-check thresholds, replay and IK, placement search, retiming."""

    scoring: ScoringCurves = Field(default_factory=ScoringCurves, title="scoring curves")
    precheck: PrecheckConfig = Field(default_factory=PrecheckConfig, title="pre-check thresholds (s, m, deg)")
    replay: ReplayParams = Field(default_factory=ReplayParams, title="replay and IK")
    placement_search: PlacementParams = Field(default_factory=PlacementParams, title="placement search (placement = search)")
    fixed_offset_m: tuple[float, float, float] = Field((0.0, 0.0, 0.0), title="fixed placement offset (m)",
                                                       description="placement = fixed: the demonstration's shift (x, y, z)")
    fixed_yaw_deg: float = Field(0.0, ge=-180, le=180, title="fixed placement yaw (deg)")
    retime_search: RetimeParams = Field(default_factory=RetimeParams, title="retime search (retime = on)")


def score_params(weights: Weights, curves: ScoringCurves) -> ScoreParams:
    return ScoreParams(weights=weights.as_tuple(), pos_curve=curves.pos_curve, rot_curve=curves.rot_curve,
                       collision=curves.collision)


def verdict_params(placement: str, retime: bool, adv: AdvancedSettings) -> VerdictParams:
    return VerdictParams(placement=placement, search=adv.placement_search, fixed_offset_m=adv.fixed_offset_m,
                         fixed_yaw_deg=adv.fixed_yaw_deg, retime=adv.retime_search if retime else None)
