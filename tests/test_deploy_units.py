"""Deployment pieces with known answers: wire protocol, temporal ensembling, safety clamp."""

from __future__ import annotations

import pickle
from pathlib import Path

import msgpack
import numpy as np
import pytest

from vista_core.deploy import protocol as P
from vista_core.deploy.config import SafetyConfig
from vista_core.deploy.ensemble import Chunk, TemporalEnsembler
from vista_core.deploy.safety import clamp_target, rotation_angle

IDENT = np.array([0, 0, 0, 1.0])


def command(**kw) -> P.Command:
    base = dict(robot_id="r1", seq=1, t_ns=10, poses=np.tile([0.1, 0.2, 0.3, 0, 0, 0, 1.0], (2, 1)), gripper=np.array([0.01, 0.02]))
    base.update(kw)
    return P.Command(**base)


def test_messages_round_trip():
    obs = P.Observation("rm75-1", 7, 123_456, np.arange(16, dtype=np.float64),
                        {"left_wrist": np.random.default_rng(0).integers(0, 255, (8, 8, 3), dtype=np.uint8)}, "task", "rm75")
    back = P.decode(P.encode(obs), P.Observation)
    assert (back.robot_id, back.seq, back.t_ns, back.task) == ("rm75-1", 7, 123_456, "task")
    np.testing.assert_array_equal(back.state, obs.state)
    np.testing.assert_array_equal(back.images["left_wrist"], obs.images["left_wrist"])
    ch = P.ActionChunk("r1", 3, 99, 0.05, np.zeros((4, 2, 7)) + [0, 0, 0, 0, 0, 0, 1], np.zeros((4, 2)), "tiny@v0001", "sat-a", 1.5)
    back = P.decode(P.encode(ch))
    assert isinstance(back, P.ActionChunk) and back.model_version == "tiny@v0001" and back.poses.shape == (4, 2, 7)
    cmd = P.decode(P.encode(command(source_t_ns=5)), P.Command)
    assert cmd.source_t_ns == 5 and cmd.gripper.tolist() == [0.01, 0.02]


@pytest.mark.parametrize("payload, reason", [
    (b"\x00garbage", "not msgpack"),
    (pickle.dumps({"schema": "vista.command"}), "not msgpack"),
    (msgpack.packb([1, 2]), "not a map"),
    (msgpack.packb({"schema": "vista.nope", "v": 1}), "unknown schema"),
    (msgpack.packb({"schema": "vista.command", "v": 99}), "protocol version"),
    (msgpack.packb({"schema": "vista.command", "v": 1, "robot_id": "r1"}), "missing field"),
])
def test_malformed_bytes_are_rejected_with_a_reason(payload, reason):
    with pytest.raises(P.ProtocolError, match=reason):
        P.decode(payload)


def _body(**over):
    body = msgpack.unpackb(P.encode(command()), raw=False)
    body.update(over)
    return msgpack.packb(body, use_bin_type=True)


@pytest.mark.parametrize("over, reason", [
    ({"extra": 1}, "unknown fields"),
    ({"seq": "one"}, "must be int"),
    ({"robot_id": "r1/../x"}, "not a valid identifier"),
    ({"poses": {"nd": "object", "shape": [2, 7], "data": b""}}, "not allowed"),
    ({"poses": {"nd": "float64", "shape": [2, 7], "data": b"\x00" * 8}}, "bytes for shape"),
    ({"poses": {"nd": "float64", "shape": [2, 7], "data": np.full((2, 7), np.nan).tobytes()}}, "non-finite"),
    ({"poses": {"nd": "float64", "shape": [2, 6], "data": np.zeros((2, 6)).tobytes()}}, r"\(A, 7\)"),
    ({"poses": {"nd": "int64", "shape": [2, 7], "data": np.zeros((2, 7), np.int64).tobytes()}}, "float array"),
    ({"gripper": {"nd": "float64", "shape": [3], "data": np.zeros(3).tobytes()}}, "gripper"),
    ({"poses": {"nd": "float64", "shape": [2, 7], "data": np.zeros((2, 7)).tobytes()}}, "zero length"),
])
def test_invalid_fields_are_rejected(over, reason):
    with pytest.raises(P.ProtocolError, match=reason):
        P.decode(_body(**over), P.Command)


def test_satellite_config_json():
    cfg = P.SatelliteConfig("sat-a", 3, [{"robot_id": "r1", "control_hz": 20}], {"kind": "scripted"})
    assert P.SatelliteConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(P.ProtocolError):
        P.SatelliteConfig.from_json(b"{not json")
    with pytest.raises(P.ProtocolError, match="robot_id"):
        P.SatelliteConfig.from_json(b'{"satellite_id": "s", "generation": 1, "robots": [{"robot_id": "a b"}], "model": {}}')


def const_chunk(t0_s: float, value: float, h: int = 10, dt: float = 0.1, version: str = "v") -> Chunk:
    poses = np.zeros((h, 1, 7))
    poses[:, 0, :3] = value
    poses[:, 0, 6] = 1.0
    return Chunk(int(t0_s * 1e9), dt, poses, np.full((h, 1), value), version)


def test_act_ensemble_equals_the_hand_computed_average():
    ens = TemporalEnsembler("act", m=0.5, max_age_s=10)
    # three chunks all covering t = 0.5 s, added out of order: oldest first is 1.0, 2.0, 4.0
    ens.add(const_chunk(0.2, 2.0, version="b"))
    ens.add(const_chunk(0.0, 1.0, version="a"))
    ens.add(const_chunk(0.4, 4.0, version="c"))
    out = ens.target_at(int(0.5e9))
    w = np.exp(-0.5 * np.arange(3))
    expected = (w @ [1.0, 2.0, 4.0]) / w.sum()  # (1 + 2 e^-0.5 + 4 e^-1) / (1 + e^-0.5 + e^-1) = 1.8662
    np.testing.assert_allclose(out.poses[0, :3], expected, rtol=1e-12)
    np.testing.assert_allclose(out.gripper, [expected], rtol=1e-12)
    assert out.n_chunks == 3 and out.model_version == "c" and out.source_t_ns == int(0.4e9)
    assert expected == pytest.approx(1.8662, abs=1e-4)
    # step indices: the chunk starting at 0.2 s contributes its step 3 at t = 0.5 s
    assert ens.chunks[1].step_at(int(0.5e9)) == 3


def test_latest_mode_and_expiry():
    ens = TemporalEnsembler("latest", max_age_s=0.45)
    ens.add(const_chunk(0.0, 1.0))
    ens.add(const_chunk(0.2, 2.0))
    assert ens.target_at(int(0.3e9)).poses[0, 0] == 2.0
    # at 0.5 s the first chunk is older than max_age: only the second one counts
    assert TemporalEnsembler("act", 0.01, max_age_s=0.45).target_at(0) is None
    ens2 = TemporalEnsembler("act", 0.01, max_age_s=0.45)
    ens2.add(const_chunk(0.0, 1.0))
    ens2.add(const_chunk(0.2, 2.0))
    assert ens2.target_at(int(0.5e9)).poses[0, 0] == 2.0
    assert ens2.target_at(int(5e9)) is None and ens2.chunks == []  # past every chunk's end


def test_quaternions_are_averaged_on_one_hemisphere():
    ens = TemporalEnsembler("act", m=0.0, max_age_s=10)
    a = const_chunk(0.0, 0.0)
    b = const_chunk(0.0, 0.0)
    b.poses[:, 0, 3:] = -IDENT  # the same rotation, opposite sign
    ens.add(a)
    ens.add(b)
    np.testing.assert_allclose(ens.target_at(0).poses[0, 3:], IDENT)


def test_safety_clamp_known_values():
    lim = SafetyConfig(workspace_min=(-1, -1, 0.1), workspace_max=(1, 1, 1), max_step_m=0.03, max_step_rad=0.1,
                       gripper_min_m=0.0, gripper_max_m=0.08)
    prev = np.array([[0.5, 0.0, 0.5, 0, 0, 0, 1.0]])
    target = np.array([[0.5 + 0.3, 0.4, 0.5, 0, 0, np.sin(0.25), np.cos(0.25)]])  # 0.5 m away, 0.5 rad about z
    poses, grip, changed = clamp_target(target, np.array([0.2]), prev, lim)
    assert changed
    np.testing.assert_allclose(poses[0, :3], [0.5 + 0.3 * 0.06, 0.4 * 0.06, 0.5], atol=1e-12)  # 0.03 m along the step
    assert rotation_angle(prev[0, 3:], poses[0, 3:]) == pytest.approx(0.1, abs=1e-9)
    np.testing.assert_allclose(poses[0, 3:], [0, 0, np.sin(0.05), np.cos(0.05)], atol=1e-12)  # same axis
    assert grip.tolist() == [0.08]
    inside = np.array([[0.51, 0.0, 0.5, 0, 0, 0, 1.0]])
    p2, g2, changed2 = clamp_target(inside, np.array([0.05]), prev, lim)
    assert not changed2 and np.array_equal(p2, inside)
    low = np.array([[0.5, 0.0, 0.49, 0, 0, 0, 1.0]])
    p3, _, _ = clamp_target(low, np.array([0.05]), np.array([[0.5, 0.0, 0.11, 0, 0, 0, 1.0]]), lim)
    assert p3[0, 2] == pytest.approx(0.14)  # step-limited first, then inside the box
    p4, _, ch4 = clamp_target(np.array([[0.5, 0.0, 0.09, 0, 0, 0, 1.0]]), np.array([0.05]), np.array([[0.5, 0, 0.1, 0, 0, 0, 1.0]]), lim)
    assert ch4 and p4[0, 2] == 0.1  # clipped onto the workspace floor


# --- the router's rules, admission, typed health -------------------------------------------------


def test_hostile_deploy_rules_deny_by_default_and_name_each_nodes_own_keys():
    from vista_core.deploy.session import GRANTS, Security, grants_table

    sec = Security(users={"host": "h", "robot-a": "x", "robot-b": "y", "satellite-s": "z", "operator": "o"}, host_user="host",
                   robots={"a": "robot-a", "b": "robot-b"}, satellites={"s": "satellite-s"}, operators={"operator"})
    acl = sec.acl()
    assert acl["default_permission"] == "deny" and all(r["permission"] == "allow" for r in acl["rules"])
    rules = {r["id"]: r for r in acl["rules"]}
    by_user: dict[str, list] = {}
    for pol in acl["policies"]:
        users = [u for s in acl["subjects"] if s["id"] in pol["subjects"] for u in s["usernames"]]
        for u in users:
            by_user.setdefault(u, []).extend(rules[r] for r in pol["rules"])
    robot_keys = {k for r in by_user["robot-a"] for k in r["key_exprs"]}
    assert robot_keys == {"vista/robots/a/obs", "vista/health/robots/a", "vista/robots/a/cmd", "vista/alive/robots/a"}
    assert not any("*" in k for k in robot_keys)  # a robot's rules are exact keys: a wildcard includes nothing of them
    assert {k for r in by_user["operator"] for k in r["key_exprs"]} == {"vista/host/status"}
    sent = {(m, k) for r in by_user["satellite-s"] if r["flows"] == ["ingress"] for m in r["messages"] for k in r["key_exprs"]}
    assert ("query", "vista/robots/*/cmd") not in sent and ("put", "vista/models/published") not in sent
    assert not any(m == "query" for m, _ in sent)  # a satellite never queries anything: no command, no configuration
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert grants_table() in readme  # the README's table is the rules the router gets
    assert len(GRANTS) == grants_table().count("\n") - 1


def test_hostile_deploy_admission_bounds():
    from vista_core.deploy.admission import RateLimiter, seq_problem, timestamp_problem

    clock = [0.0]
    gate = RateLimiter(10.0, 3, clock=lambda: clock[0])
    assert [gate.allow("r") for _ in range(5)] == [True, True, True, False, False]  # the burst, then nothing
    clock[0] += 0.1
    assert gate.allow("r") and not gate.allow("r") and gate.allow("other")  # 10/s refills one in 0.1 s; per sender
    now = 10**18
    assert timestamp_problem(now + 10**8, now, 0.25, 1.0) is None
    assert "future timestamp" in timestamp_problem(now + 3600 * 10**9, now, 0.25, 1.0)
    assert "stale timestamp" in timestamp_problem(now - 2 * 10**9, now, 0.25, 1.0)
    epoch = now - 10 * 10**9  # a stream 10 s old at 20 Hz has counted at most 16 + 200
    assert seq_problem(216, epoch, now, 20.0, 0.25) is None
    assert "seq jump" in seq_problem(217, epoch, now, 20.0, 0.25)
    assert "future epoch" in seq_problem(1, now + 10**9, now, 20.0, 0.25)
    assert seq_problem(0, epoch, now, 20.0, 0.25) is not None


@pytest.mark.parametrize("status, reason", [
    ({"rejected_by_robot": {"r1": "many"}}, "rejected_by_robot must be counts_by_id"),
    ({"robots": [["nested"]]}, "robots must be ids"),
    ({"chunks_sent": float("nan")}, "chunks_sent must be int"),
    ({"mean_batch": True}, "mean_batch must be float"),
    ({"evil": 1}, "unknown fields"),
])
def test_hostile_deploy_health_is_typed(status, reason):
    msg = msgpack.unpackb(P.encode(P.Health("s1", "satellite", 1, {})), raw=False)
    msg["status"] = status
    with pytest.raises(P.ProtocolError, match=reason):
        P.decode(msgpack.packb(msg, use_bin_type=True), P.Health)


def test_hostile_deploy_an_array_shape_that_overflows_is_a_protocol_error():
    body = msgpack.unpackb(P.encode(command()), raw=False)
    for shape in ([1 << 23] * 4, [1 << 22] * 9, [2, -1], [True, 7]):
        body["poses"] = {"nd": "float64", "shape": shape, "data": b"\x00" * 8}
        with pytest.raises(P.ProtocolError):
            P.decode(msgpack.packb(body, use_bin_type=True))


def test_hostile_deploy_secret_files_and_tokens(tmp_path):
    from vista_core.deploy.config import check_secret, private_dir

    key = tmp_path / "k.key"
    key.write_text("tok\n")
    key.chmod(0o640)
    from vista_core.deploy.config import check_private_file

    with pytest.raises(ValueError, match="mode 0640"):
        check_private_file(key, "key file")
    for bad in ("abc\nmallory:pw", "a:b", "two words", ""):
        with pytest.raises(ValueError, match="one token"):
            check_secret(bad, "u", "its password")
    assert check_secret("Zx-_.~+/=9", "u", "x") == "Zx-_.~+/=9"
    with pytest.raises(ValueError, match="inside the git work tree"):
        private_dir(Path(__file__).resolve().parents[1] / ".vista-deploy", "workdir")
    assert private_dir(tmp_path / "state", "x").stat().st_mode & 0o777 == 0o700
