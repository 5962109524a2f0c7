"""The scoring path's settings (pre-check, replay, IK, placement, retiming, scores, robot specs):
validated on construction, dumped and hashed exactly as the catalog has always keyed them, and
usable as Prefect parameter types (pydantic validates and describes them)."""

import math

import pytest

from vista_core.ingest import _hash, score_version, verdict_key
from vista_core.precheck import PrecheckConfig
from vista_core.replay.engine import ReplayParams
from vista_core.replay.ik import IKParams
from vista_core.replay.placement import PlacementParams, RetimeParams
from vista_core.replay.verdict import VerdictParams
from vista_core.scoring.aggregate import ScoreParams
from vista_core.scoring.curves import CollisionMap, GCurve

# the keys catalogs written since the scorer's settings were pydantic models carry: a changed dump
# would make every stored replay look stale (an ingest would replay the whole corpus again)
SCORE_VERSIONS = {
    "default": (ScoreParams, {}, "fb85817b9ebb1f00"),
    "weights": (ScoreParams, {"weights": (0.5, 1.5, 1)}, "3808d32fe58ebf83"),
    "curves": (ScoreParams, {"pos_curve": {"d_min": 1, "d_max": 10, "d_scale": 5},
                             "collision": {"d_col_min": 0, "d_col_max": 0.05}}, "422f3f64e60d55fb"),
}
DUMP_HASHES = {
    "replay default": (lambda: ReplayParams().model_dump(exclude={"keep_diagnostics"}), "bb7fb052582b2bdd"),
    "replay changed": (lambda: ReplayParams(control_hz=25, home="paper", ik=IKParams(collision_avoidance=False, max_iters=20))
                       .model_dump(exclude={"keep_diagnostics"}), "d99825a69c90f7aa"),
    # the verdict's part of the key (issue 34 changed the search -- lattice seeds, full-replay check
    # and polish -- so searched replays are keyed anew; a fixed placement's key no longer holds the
    # search's settings, which its replay does not depend on)
    "verdict search": (lambda: verdict_key(VerdictParams(placement="search")), "2cf1698b01e7ad91"),
    "verdict fixed, retimed": (lambda: verdict_key(VerdictParams(placement="fixed", fixed_offset_m=(0.1, 0, -0.05), fixed_yaw_deg=30,
                                                                 retime=RetimeParams(k_max=4))), "f48aebd75e0c1e3f"),
    "verdict search box": (lambda: verdict_key(VerdictParams(placement="search", search=PlacementParams(box_m=0.1, waypoints=5))),
                           "78bbfb4000124a77"),
    "precheck": (lambda: PrecheckConfig().model_dump(), "3449a14be83388f2"),
}


@pytest.mark.parametrize("case", sorted(SCORE_VERSIONS))
def test_score_versions_are_the_catalogs(case):
    cls, kw, expected = SCORE_VERSIONS[case]
    assert score_version(cls(**kw)) == expected


@pytest.mark.parametrize("case", sorted(DUMP_HASHES))
def test_replay_keys_are_the_catalogs(case):
    make, expected = DUMP_HASHES[case]
    assert _hash(make()) == expected


def test_dump_shapes():
    r = ReplayParams(control_hz=25)
    d = r.model_dump()
    assert d["control_hz"] == 25.0 and isinstance(d["control_hz"], float)  # ints given for floats become floats
    assert d["ik"]["max_iters"] == 8 and list(d)[:4] == ["control_hz", "home", "settle", "physics_hz"]
    v = VerdictParams().model_dump()
    assert v["fixed_offset_m"] == (0.0, 0.0, 0.0) and v["retime"] is None  # tuples stay tuples (python mode)
    assert VerdictParams().model_dump(mode="json")["fixed_offset_m"] == [0.0, 0.0, 0.0]
    assert r.model_copy(update={"keep_diagnostics": True}).keep_diagnostics is True and r.keep_diagnostics is False
    assert ReplayParams(control_hz=25) == r and ReplayParams() != r


@pytest.mark.parametrize("make, why", [
    (lambda: ReplayParams(control_hz=0), "control_hz"),
    (lambda: ReplayParams(control_hz=math.nan), "control_hz"),
    (lambda: ReplayParams(physics_hz=math.inf), "physics_hz"),
    (lambda: IKParams(max_iters=1.5), "max_iters"),
    (lambda: IKParams(max_iters=0), "max_iters"),
    (lambda: IKParams(posture_gain=2), "posture_gain"),
    (lambda: ReplayParams(ik={"max_iters": -1}), "max_iters"),
    (lambda: GCurve(d_min=5, d_max=1, d_scale=1), "d_max"),
    (lambda: CollisionMap(d_col_min=0.05, d_col_max=0.01), "d_col_max"),
    (lambda: ScoreParams(weights=(1, 1, 2)), "sum to 3"),
    (lambda: ScoreParams(weights=(1, 2)), "weights"),
    (lambda: PrecheckConfig(decode_check="all"), "decode_check"),
    (lambda: VerdictParams(placement="anywhere"), "placement"),
    (lambda: PlacementParams(box_m=2), "box_m"),
    (lambda: RetimeParams(k_max=0.5), "k_max"),
])
def test_bad_settings_are_refused_by_name(make, why):
    with pytest.raises(ValueError, match=why):
        make()


def test_lax_inputs_are_read_as_their_types():
    ik = IKParams(max_iters=3.0, collision_avoidance=0)
    assert ik.max_iters == 3 and isinstance(ik.max_iters, int) and ik.collision_avoidance is False
    assert ReplayParams(ik={"max_iters": 4}).ik == IKParams(max_iters=4)
    assert VerdictParams(fixed_offset_m=[0, 0, 1]).fixed_offset_m == (0.0, 0.0, 1.0)


def test_pydantic_validates_and_describes_them():
    """What Prefect does with a flow parameter of these types: validates JSON into them and shows
    their fields, descriptions and bounds in the run form."""
    from pydantic import TypeAdapter

    from flows.ingest import IngestParameters

    ta = TypeAdapter(ReplayParams)
    r = ta.validate_python({"control_hz": 25, "ik": {"max_iters": 3}})
    assert isinstance(r, ReplayParams) and isinstance(r.ik, IKParams) and (r.control_hz, r.ik.max_iters) == (25.0, 3)
    assert ta.validate_python(r) == r
    with pytest.raises(ValueError):
        ta.validate_python({"control_hz": -1})
    assert ta.dump_python(r, mode="json")["ik"]["max_iters"] == 3
    schema = ta.json_schema()
    props = schema["properties"]
    assert props["control_hz"]["exclusiveMinimum"] == 0 and "IK and controller ticks" in props["control_hz"]["description"]
    assert "keep_diagnostics" not in props  # set by the run, not a form field
    p = IngestParameters(source="raw", advanced={"replay": ReplayParams(control_hz=20)},
                         weights={"continuity": 0.5, "self_collision": 1.5, "fidelity": 1})
    back = IngestParameters.model_validate(p.model_dump(mode="json"))
    assert back == p and isinstance(back.advanced.replay, ReplayParams) and back.scoring.weights == (0.5, 1.5, 1.0)
    form = IngestParameters.model_json_schema()
    assert {"ReplayParams", "IKParams", "GCurve", "PrecheckConfig", "PlacementParams", "RetimeParams"} <= set(form["$defs"])
    assert form["$defs"]["PrecheckConfig"]["properties"]["min_samples"]["minimum"] == 2
    # a form shows the record's own docstring, never the signature dataclasses write for one without
    assert form["$defs"]["PrecheckConfig"]["description"] == "Pre-check thresholds (seconds, metres, degrees)."
    assert "description" not in form["$defs"]["ReplayParams"]


def test_robot_specs_load_and_refuse_by_name(tmp_path):
    import yaml

    import robots
    from vista_core.embodiment import EmbodimentError, load_spec

    spec = load_spec(robots.resolve("rm75"))
    assert set(spec.arms) == {"left", "right"} and spec.alignment.axes_wxyz == (1.0, 0.0, 0.0, 0.0)
    assert all(isinstance(v, float) for v in spec.velocity_limits.values()) and spec.controller[0].kp > 0
    raw = yaml.safe_load((robots.resolve("rm75") / "embodiment.yaml").read_text())

    def refused(change, why):
        bad = yaml.safe_load(yaml.safe_dump(raw))
        change(bad)
        (tmp_path / "embodiment.yaml").write_text(yaml.safe_dump(bad))
        with pytest.raises(EmbodimentError, match=why):
            load_spec(tmp_path)

    refused(lambda d: d.pop("velocity_limits"), "missing velocity_limits")
    refused(lambda d: d["arms"].update(middle=d["arms"]["left"]), "must be one of 'left', 'right'")
    refused(lambda d: d["controller"][0].update(kp=-1), r"EmbodimentSpec.controller\[0\]: ControllerGroup.kp: must be > 0")
    refused(lambda d: d["controller"][0].update(kp=".nan"), "ControllerGroup.kp: expected a number")
    refused(lambda d: d["arms"]["left"].update(joints=[]), "needs at least 1")
    refused(lambda d: d.update(table_height_m=float("inf")), "finite")
    refused(lambda d: d["velocity_limits"].update({next(iter(d["velocity_limits"])): 0}), "velocity limits must be > 0")
    raw["notes"] = "an unknown key is ignored, as before"
    (tmp_path / "embodiment.yaml").write_text(yaml.safe_dump(raw))
    assert load_spec(tmp_path) == spec


def test_a_cross_field_rule_is_a_validation_error_through_pydantic():
    from pydantic import TypeAdapter, ValidationError

    with pytest.raises(ValidationError, match="d_max must exceed d_min"):
        TypeAdapter(GCurve).validate_python({"d_min": 5, "d_max": 1, "d_scale": 1})
    with pytest.raises(ValidationError, match="must be > 0"):
        TypeAdapter(ScoreParams).validate_python({"pos_curve": {"d_min": 1, "d_max": 2, "d_scale": 0}})


def test_a_fixed_placements_key_does_not_move_with_the_search_settings(tmp_path):
    from vista_core.ingest import replay_hash

    robot = tmp_path / "robot"
    robot.mkdir()
    (robot / "model.xml").write_text("<mujoco/>")
    fixed = VerdictParams(placement="fixed", fixed_offset_m=(0.1, 0, 0))
    assert replay_hash(robot, ReplayParams(), fixed) == replay_hash(robot, ReplayParams(), fixed.model_copy(
        update={"search": PlacementParams(box_m=0.1)}))
    searched = VerdictParams(placement="search")
    assert replay_hash(robot, ReplayParams(), searched) != replay_hash(robot, ReplayParams(), searched.model_copy(
        update={"search": PlacementParams(box_m=0.1)}))
