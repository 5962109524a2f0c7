"""The shipped robot models against the reference models in ../shared/robots (read-only).

Frame correspondence (ours -> reference):
- rm75: ``<side>_base_link`` .. ``<side>_link_7`` = RealMan URDF ``base_link`` .. ``link_7``
  (``<side>_flange`` site = ``link_7``); also vs the modified-DH table of SPEC §6.
- acone: ``<side>_link6`` (``<side>_flange`` site) relative to ``<side>_base_link`` = X5.urdf
  ``link6`` relative to ``base_link`` (our links 3-5 drop the URDF's two x-flips; link6 agrees).
- r1pro: every torso/arm link and ``*_gripper_link`` relative to ``base_link`` = Galaxea URDF.
"""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import robots
from vista_core.collision_fit import outside_distance, read_stl
from vista_core.embodiment import EmbodimentError, load_embodiment

SHARED = Path(__file__).resolve().parents[2] / "shared" / "robots"
N_CONFIGS = 500


# ------------------------------------------------------------------ reference URDF kinematics
class UrdfChain:
    """Forward kinematics of a URDF, in numpy (origins xyz/rpy, revolute/prismatic/fixed)."""

    def __init__(self, path: Path):
        root = ET.parse(path).getroot()
        self.joints = {}
        for j in root.findall("joint"):
            o = j.find("origin")
            xyz = np.array([float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()])
            rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
            a = j.find("axis")
            axis = np.array([float(v) for v in a.get("xyz").split()]) if a is not None else np.zeros(3)
            T = np.eye(4)
            T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()  # URDF: fixed-axis roll, pitch, yaw
            T[:3, 3] = xyz
            self.joints[j.find("child").get("link")] = (j.get("name"), j.get("type"), j.find("parent").get("link"), T, axis)

    def pose(self, link: str, q: dict[str, float], base: str) -> np.ndarray:
        T = np.eye(4)
        while link != base:
            name, kind, parent, T0, axis = self.joints[link]
            J = np.eye(4)
            if kind in ("revolute", "continuous"):
                J[:3, :3] = Rotation.from_rotvec(axis * q.get(name, 0.0)).as_matrix()
            elif kind == "prismatic":
                J[:3, 3] = axis * q.get(name, 0.0)
            T = T0 @ J @ T
            link = parent
        return T


def body_pose(m, d, name: str) -> np.ndarray:
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
    T = np.eye(4)
    T[:3, :3] = d.xmat[b].reshape(3, 3)
    T[:3, 3] = d.xpos[b]
    return T


def rel(Ta, Tb):
    return np.linalg.inv(Ta) @ Tb


def assert_same_frame(A, B, what):
    dp = np.linalg.norm(A[:3, 3] - B[:3, 3])
    R = A[:3, :3].T @ B[:3, :3]
    ang = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert dp <= 1e-3, f"{what}: position off by {dp * 1000:.3f} mm"
    assert ang <= 0.1, f"{what}: orientation off by {ang:.4f} deg"
    return dp, ang


def random_configs(e, joints, n, seed=0):
    m = e.model
    rng = np.random.default_rng(seed)
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints]
    lo, hi = m.jnt_range[ids, 0], m.jnt_range[ids, 1]
    return ids, rng.uniform(lo, hi, size=(n, len(ids)))


def run_fk(e, joints, ours, theirs, chain, base_ours, base_theirs, name_map, n=N_CONFIGS):
    m = e.model
    d = mujoco.MjData(m)
    ids, Q = random_configs(e, joints, n)
    worst = (0.0, 0.0)
    for q in Q:
        d.qpos[:] = e.home_qpos
        d.qpos[[m.jnt_qposadr[i] for i in ids]] = q
        mujoco.mj_kinematics(m, d)
        qref = {name_map(j): v for j, v in zip(joints, q)}
        Tb = body_pose(m, d, base_ours)
        for o, t in zip(ours, theirs):
            dp, ang = assert_same_frame(rel(Tb, body_pose(m, d, o)), chain.pose(t, qref, base_theirs), f"{o} vs {t} at q={np.round(q, 3)}")
            worst = (max(worst[0], dp), max(worst[1], ang))
    return worst


# --------------------------------------------------------------------------------- FK tests
@pytest.mark.parametrize("side", ["left", "right"])
def test_rm75_matches_realman_urdf(side):
    e = robots.load("rm75")
    chain = UrdfChain(SHARED / "realman_rm75b/urdf/RM75-B.urdf")
    joints = [f"{side}_joint_{i}" for i in range(1, 8)]
    links = [f"link_{i}" for i in range(1, 8)]
    worst = run_fk(e, joints, [f"{side}_{l}" for l in links], links, chain, f"{side}_base_link", "base_link",
                   lambda j: j.split(f"{side}_")[1])
    assert worst[0] < 1e-5 and worst[1] < 1e-3  # exact construction from the same DH table


def test_rm75_matches_modified_dh_table():
    """Flange at q = 0 is (0, 0, 0.8505) and random configurations follow T = Rx(alpha) Tz(d) Rz(q)."""
    e = robots.load("rm75")
    m, d = e.model, mujoco.MjData(e.model)
    D = [0.2405, 0, 0.256, 0, 0.210, 0, 0.144]
    A = [0, -np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2]
    joints = [f"left_joint_{i}" for i in range(1, 8)]
    ids, Q = random_configs(e, joints, 100, seed=1)
    Q[0] = 0
    for q in Q:
        T = np.eye(4)
        for a, dd, th in zip(A, D, q):
            Rx = np.eye(4); Rx[1:3, 1:3] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
            Tz = np.eye(4); Tz[2, 3] = dd
            Rz = np.eye(4); Rz[:2, :2] = [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]
            T = T @ Rx @ Tz @ Rz
        d.qpos[:] = e.home_qpos
        d.qpos[[m.jnt_qposadr[i] for i in ids]] = q
        mujoco.mj_kinematics(m, d)
        flange = np.eye(4)
        s = e.arms["left"].flange_site_id
        flange[:3, :3], flange[:3, 3] = d.site_xmat[s].reshape(3, 3), d.site_xpos[s]
        assert_same_frame(rel(body_pose(m, d, "left_base_link"), flange), T, "DH flange")
    # q = 0 is the first sample
    d.qpos[:] = 0
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site_xpos[e.arms["left"].flange_site_id] - body_pose(m, d, "left_base_link")[:3, 3], [0, 0, 0.8505], atol=1e-9)


@pytest.mark.parametrize("side", ["left", "right"])
def test_acone_arm_matches_x5_urdf(side):
    e = robots.load("acone")
    chain = UrdfChain(SHARED / "arx_x5/X5.urdf")
    joints = [f"{side}_joint{i}" for i in range(1, 7)]
    run_fk(e, joints, [f"{side}_link6", f"{side}_link2"], ["link6", "link2"], chain, f"{side}_base_link", "base_link",
           lambda j: j.split(f"{side}_")[1])


def test_acone_tcp_is_gripper_centre():
    e = robots.load("acone")
    d = e.make_data()
    for arm in e.arms.values():
        T6 = np.eye(4)
        T6[:3, :3], T6[:3, 3] = d.site_xmat[arm.flange_site_id].reshape(3, 3), d.site_xpos[arm.flange_site_id]
        np.testing.assert_allclose(d.site_xpos[arm.ee_site_id], T6[:3, 3] + T6[:3, 0] * 0.1424, atol=1e-9)


def test_r1pro_matches_galaxea_urdf():
    e = robots.load("r1pro")
    chain = UrdfChain(SHARED / "galaxea_r1pro/robot.urdf")
    joints = [f"torso_joint{i}" for i in range(1, 5)] + [f"{s}_arm_joint{i}" for s in ("left", "right") for i in range(1, 8)]
    links = [f"torso_link{i}" for i in range(1, 5)] + [f"{s}_arm_link{i}" for s in ("left", "right") for i in range(1, 8)] + \
        ["left_gripper_link", "right_gripper_link"]
    run_fk(e, joints, links, links, chain, "base_link", "base_link", lambda j: j)


# ------------------------------------------------------------------------ collision geometry
def body_geoms(m, body: str) -> list[dict]:
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
    out = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != b or m.geom_group[g] != 3:
            continue
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, m.geom_quat[g])
        R = R.reshape(3, 3)
        pos = m.geom_pos[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            h = m.geom_size[g, 1]
            out.append({"type": "capsule", "a": pos - R[:, 2] * h, "b": pos + R[:, 2] * h, "r": m.geom_size[g, 0]})
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            out.append({"type": "box", "center": pos, "half": m.geom_size[g], "R": R})
    return out


def coverage(m, body: str, mesh: Path) -> float:
    v = read_stl(mesh)
    return float(np.mean(outside_distance(v, body_geoms(m, body)) <= 0.005))


@pytest.mark.parametrize("link", ["base_link"] + [f"link_{i}" for i in range(1, 8)])
def test_rm75_primitives_cover_realman_meshes(link):
    m = robots.load("rm75").model
    for side in ("left", "right"):
        assert coverage(m, f"{side}_{link}", SHARED / f"realman_rm75b/meshes/{link}.STL") >= 0.99


R1_LINKS = ["base_link"] + [f"torso_link{i}" for i in range(1, 5)] + [f"{s}_arm_base_link" for s in ("left", "right")] + \
    [f"{s}_arm_link{i}" for s in ("left", "right") for i in range(1, 8)] + ["left_gripper_link", "right_gripper_link"]


@pytest.mark.parametrize("link", R1_LINKS)
def test_r1pro_primitives_cover_galaxea_boxes(link):
    m = robots.load("r1pro").model
    assert coverage(m, link, SHARED / f"galaxea_r1pro/meshes/{link}_collision.STL") >= 0.99


# ------------------------------------------------------------------------------- home, limits
@pytest.mark.parametrize("name", ["rm75", "acone", "r1pro"])
def test_home_is_clear_and_in_front_at_table_height(name):
    e = robots.load(name)
    d = e.make_data()
    dist, pair = e.min_pair_distance(d, cutoff=1.0)
    assert dist >= 0.020, f"{e.pair_names(pair)} only {dist * 1000:.1f} mm apart at home"
    table = e.spec.table_height_m
    for arm in e.arms:
        pos, _ = e.home_tcp(arm)
        assert pos[0] > 0.2, f"{arm} TCP not in front: {pos}"
        assert table + 0.05 <= pos[2] <= table + 0.4, f"{arm} TCP at z={pos[2]:.3f}, table at {table}"
        assert (pos[1] > 0) == (arm == "left")


@pytest.mark.parametrize("name", ["rm75", "acone", "r1pro"])
def test_every_actuated_joint_has_velocity_and_force_limits(name):
    e = robots.load(name)
    m = e.model
    actuated = {int(m.actuator_trnid[i, 0]) for i in range(m.nu)}
    movable = {j for j in range(m.njnt) if int(m.jnt_type[j]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))}
    assert actuated == movable  # no passive joint, no joint without a servo
    for i in range(m.nu):
        j = int(m.actuator_trnid[i, 0])
        assert m.actuator_forcelimited[i] and 0 < m.actuator_forcerange[i, 1] < 1e4 and m.actuator_forcerange[i, 0] == -m.actuator_forcerange[i, 1]
        assert m.actuator_gainprm[i, 0] > 0 and m.actuator_biasprm[i, 1] == -m.actuator_gainprm[i, 0]  # position servo
        assert np.isfinite(e.velocity_limit[m.jnt_dofadr[j]]) and e.velocity_limit[m.jnt_dofadr[j]] > 0
        assert m.jnt_limited[j] and m.jnt_range[j, 0] < m.jnt_range[j, 1]


def test_published_limits_and_speeds():
    rows = {r["name"]: r for r in robots.load("rm75").joint_table()}
    assert rows["left_joint_2"]["range"] == pytest.approx([-2.2689, 2.2689]) and rows["left_joint_7"]["range"] == pytest.approx([-6.28, 6.28])
    assert rows["left_joint_1"]["velocity_limit"] == 3.14 and rows["right_joint_5"]["velocity_limit"] == 3.92
    rows = {r["name"]: r for r in robots.load("acone").joint_table()}
    assert rows["left_joint2"]["range"] == pytest.approx([0.0, 3.665]) and rows["left_joint4"]["velocity_limit"] == 5.0
    rows = {r["name"]: r for r in robots.load("r1pro").joint_table()}
    assert rows["right_arm_joint2"]["range"] == pytest.approx([-np.pi, 0.1745]) and rows["torso_joint1"]["velocity_limit"] == 1.5


def _ik(e, arm, target_pos, target_quat, q0):
    """Damped least squares on the site pose within joint limits (test-side, independent of replay)."""
    from scipy.optimize import least_squares

    m = e.model
    d = mujoco.MjData(m)
    a = e.arms[arm]
    jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in a.joint_names]
    lo, hi = m.jnt_range[jids, 0], m.jnt_range[jids, 1]

    def res(q):
        d.qpos[:] = e.home_qpos
        d.qpos[a.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        cur = np.empty(4)
        mujoco.mju_mat2Quat(cur, d.site_xmat[a.ee_site_id])
        err = np.empty(3)
        mujoco.mju_subQuat(err, target_quat, cur)
        return np.concatenate([d.site_xpos[a.ee_site_id] - target_pos, 0.2 * err])

    # a few starts (warm start, home, perturbed): bounded least squares can stall on a limit
    rng = np.random.default_rng(0)
    home = e.home_qpos[a.qpos_adr]
    starts = [np.clip(q0, lo, hi), home] + [np.clip(home + rng.normal(0, 0.3, home.size), lo, hi) for _ in range(3)]
    best = None
    for s in starts:
        sol = least_squares(res, s, bounds=(lo, hi))
        err = float(np.linalg.norm(res(sol.x)))
        margin = float(np.min(np.minimum(sol.x - lo, hi - sol.x)))
        key = (err > 1e-4, -margin if err <= 1e-4 else err)
        if best is None or key < best[0]:
            best = (key, sol.x, err, margin)
        if err <= 1e-4 and margin > 0.1:
            break
    _, q, err, margin = best
    d.qpos[:] = e.home_qpos
    d.qpos[a.qpos_adr] = q
    mujoco.mj_forward(m, d)
    return q, err, margin, d


def test_rm75_home_has_room_in_every_direction():
    """From home, each TCP reaches +-15 cm along x, y and z (5 steps each way) within joint limits
    and without a self-collision."""
    e = robots.load("rm75")
    for arm in e.arms:
        p0, q0 = e.home_tcp(arm)
        for axis in range(3):
            for sign in (1, -1):
                q = e.home_qpos[e.arms[arm].qpos_adr]
                for step in np.linspace(0.03, 0.15, 5):
                    target = p0.copy()
                    target[axis] += sign * step
                    q, err, margin, d = _ik(e, arm, target, q0, q)
                    assert err < 1e-3, f"{arm} cannot reach {sign * step:+.2f} m along {'xyz'[axis]} (err {err:.4f})"
                    assert margin > 0.02, f"{arm} at a joint limit {sign * step:+.2f} m along {'xyz'[axis]}"
                    dist, pair = e.min_pair_distance(d)
                    assert dist > 0.0, f"{arm}: {e.pair_names(pair)} collide at {sign * step:+.2f} m along {'xyz'[axis]}"


def test_gripper_width_mapping():
    e = robots.load("rm75")
    np.testing.assert_allclose(e.gripper_qpos("left", 0.05), [0.025, 0.025])
    np.testing.assert_allclose(e.gripper_qpos("left", 0.2), [0.0425, 0.0425])  # clipped to 85 mm
    d = e.make_data(e.home_qpos)
    fa, fb = (mujoco.mj_name2id(e.model, mujoco.mjtObj.mjOBJ_BODY, f"left_gripper_finger_{s}") for s in "ab")
    gap = np.linalg.norm(d.xpos[fa] - d.xpos[fb])
    assert abs(gap - 0.085) < 1e-9  # finger bodies sit at their joints: their distance is the width


# ---------------------------------------------------------------------------- user-defined robot
UR_MJCF = """<mujoco model="ur5e_like">
  <compiler angle="radian" inertiafromgeom="true" autolimits="true"/>
  <worldbody>
    <body name="base" pos="0 0 0">
      <geom type="cylinder" size="0.06 0.04" group="3" contype="0" conaffinity="0"/>
      <body name="shoulder" pos="0 0 0.163">
        <joint name="j1" axis="0 0 1" range="-6.28 6.28"/>
        <geom type="capsule" fromto="0 0 0 0 0.13 0" size="0.05" group="3" contype="0" conaffinity="0"/>
        <body name="upper" pos="0 0.138 0" quat="0.7071068 0 0.7071068 0">
          <joint name="j2" axis="0 1 0" range="-6.28 6.28"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.425" size="0.05" group="3" contype="0" conaffinity="0"/>
          <body name="fore" pos="0 -0.131 0.425">
            <joint name="j3" axis="0 1 0" range="-3.14 3.14"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.392" size="0.038" group="3" contype="0" conaffinity="0"/>
            <body name="w1" pos="0 0 0.392" quat="0.7071068 0 0.7071068 0">
              <joint name="j4" axis="0 1 0" range="-6.28 6.28"/>
              <geom type="capsule" fromto="0 0 0 0 0.127 0" size="0.035" group="3" contype="0" conaffinity="0"/>
              <body name="w2" pos="0 0.127 0">
                <joint name="j5" axis="0 0 1" range="-6.28 6.28"/>
                <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.035" group="3" contype="0" conaffinity="0"/>
                <body name="w3" pos="0 0 0.1">
                  <joint name="j6" axis="0 1 0" range="-6.28 6.28"/>
                  <site name="tool0" pos="0 0.1 0"/>
                  <site name="tcp" pos="0 0.25 0"/>
                  <geom type="capsule" fromto="0 0 0 0 0.1 0" size="0.035" group="3" contype="0" conaffinity="0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <keyframe><key name="home" qpos="0 -1.57 1.57 -1.57 -1.57 0"/></keyframe>
</mujoco>
"""
UR_YAML = """name: ur5e_like
description: a single UR5e-like 6-DoF arm written by a user
model: arm.xml
arms:
  right: {joints: [j1, j2, j3, j4, j5, j6], ee_site: tcp, flange_site: tool0}
velocity_limits: {j1: 3.14, j2: 3.14, j3: 3.14, j4: 6.28, j5: 6.28, j6: 6.28}
controller:
  - {joints: [j1, j2, j3], kp: 2000, kv: 100, force_limit: 150}
  - {joints: [j4, j5, j6], kp: 500, kv: 25, force_limit: 28}
collision:
  groups: {arm: [shoulder, upper, fore, w1, w2, w3], base: [base]}
  pairs: [[arm, arm], [arm, base]]
  min_joint_gap: 2
table_height_m: 0.0
"""


@pytest.fixture()
def user_robot(tmp_path):
    folder = tmp_path / "my_ur5e"
    folder.mkdir()
    (folder / "arm.xml").write_text(UR_MJCF)
    (folder / "embodiment.yaml").write_text(UR_YAML)
    return folder


def test_user_defined_embodiment_loads_and_shows(user_robot):
    e = load_embodiment(user_robot)
    assert e.dof == 6 and list(e.arms) == ["right"] and e.model.nu == 6
    assert e.model.actuator_forcerange[3, 1] == 28.0
    proc = subprocess.run([str(Path(sys.executable).parent / "vista"), "robots", "show", str(user_robot), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    assert d["name"] == "ur5e_like" and d["dof"] == 6 and d["n_collision_pairs"] > 0
    (arm,) = d["arms"]
    assert arm["name"] == "right" and arm["ee_site"] == "tcp" and len(arm["joints"]) == 6
    assert len(arm["home_tcp_pos"]) == 3 and abs(np.linalg.norm(arm["home_tcp_quat"]) - 1) < 1e-6


def test_bad_spec_gets_a_specific_error(user_robot):
    (user_robot / "embodiment.yaml").write_text(UR_YAML.replace(" j6: 6.28}", "}"))
    with pytest.raises(EmbodimentError, match="no velocity limit for joints \\['j6'\\]"):
        load_embodiment(user_robot)
    (user_robot / "embodiment.yaml").write_text(UR_YAML.replace("ee_site: tcp", "ee_site: nowhere"))
    with pytest.raises(EmbodimentError, match="no site 'nowhere'"):
        load_embodiment(user_robot)


def test_cli_list_and_show_json():
    vista = str(Path(sys.executable).parent / "vista")
    rows = json.loads(subprocess.run([vista, "robots", "list", "--json"], capture_output=True, text=True, timeout=120).stdout)
    assert {r["name"] for r in rows} >= {"rm75", "acone", "r1pro"}
    d = json.loads(subprocess.run([vista, "robots", "show", "r1pro", "--json"], capture_output=True, text=True, timeout=120).stdout)
    assert d["dof"] == 4 + 2 * 7 + 4 and {a["name"] for a in d["arms"]} == {"left", "right"}
    bad = subprocess.run([vista, "robots", "show", "nope"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown robot 'nope'" in bad.stderr


def test_render_home_png(tmp_path):
    out = tmp_path / "rm75.png"
    proc = subprocess.run([str(Path(sys.executable).parent / "vista"), "robots", "render", "rm75", "--out", str(out),
                           "--width", "320", "--height", "240"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    import cv2

    img = cv2.imread(str(out))
    assert img.shape == (240, 320, 3) and img.std() > 10  # a scene, not a blank frame
    bad = subprocess.run([str(Path(sys.executable).parent / "vista"), "robots", "render", "rm75", "--out", str(out),
                          "--pose", "0.1,0.2"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "rm75 has 14 arm joints; the pose gives 2 values" in bad.stderr


MASK_STATS = """
import json, sys
import cv2
import robots
from vista_core.render import pose_qpos, render_array
out = {}
for name in ("rm75", "acone", "r1pro"):
    emb = robots.load(name)
    for pose in ("home", "random"):
        mask = render_array(emb, pose_qpos(emb, pose, seed=3), width=320, height=240, segmentation=True)
        n, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype("uint8"), connectivity=8)
        out[f"{name}/{pose}"] = {"share": float(mask.mean()), "pixels": int(mask.sum()),
                                 "areas": sorted((int(a) for a in stats[1:, cv2.CC_STAT_AREA]), reverse=True)[:5],
                                 "edge": bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())}
print(json.dumps(out))
"""


def test_render_shows_the_whole_robot_as_one_region():
    """The default camera frames the whole robot, at home and in a random pose: its pixels (a
    segmentation render of the same view) form one connected region, inside the frame, filling a
    reasonable share of it. (In a subprocess: MuJoCo picks its GL backend when first imported.)"""
    import os

    proc = subprocess.run([sys.executable, "-c", MASK_STATS], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "MUJOCO_GL": "osmesa"}, cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stderr[-2000:]
    stats = json.loads(proc.stdout)
    assert len(stats) == 6
    for key, st in stats.items():
        assert 0.04 < st["share"] < 0.6, (key, st)
        assert st["areas"][0] >= 0.99 * st["pixels"], (key, st)  # one region (a few stray edge pixels at most)
        assert not st["edge"], (key, st)  # whole: nothing runs off the frame


URDF = """<robot name="two_link">
  <link name="base"/>
  <link name="upper"><collision><origin xyz="0 0 0.15"/><geometry><cylinder radius="0.03" length="0.3"/></geometry></collision>
    <inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="fore"><collision><origin xyz="0 0 0.125"/><geometry><cylinder radius="0.025" length="0.25"/></geometry></collision>
    <inertial><mass value="0.5"/><inertia ixx="0.005" iyy="0.005" izz="0.005" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="2" effort="20"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/><origin xyz="0 0 0.3"/>
    <axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" velocity="2" effort="10"/></joint>
</robot>
"""


def test_user_robot_from_a_urdf(tmp_path):
    """A URDF has no sites: the spec places the TCP site on a body; FK then follows the URDF."""
    (tmp_path / "arm.urdf").write_text(URDF)
    (tmp_path / "embodiment.yaml").write_text("""name: two_link
model: arm.urdf
arms:
  right: {joints: [shoulder, elbow], ee_site: tcp, ee_body: fore, ee_offset_m: [0, 0, 0.25]}
velocity_limits: {shoulder: 2.0, elbow: 2.0}
controller:
  - {joints: [shoulder, elbow], kp: 200, kv: 10, force_limit: 20}
collision:
  groups: {arm: [upper, fore]}
  pairs: [[arm, arm]]
""")
    e = load_embodiment(tmp_path)
    assert e.dof == 2
    d = e.make_data(np.array([0.0, 0.0]))
    pos, _ = e.site_pose(d, e.arms["right"].ee_site_id)
    np.testing.assert_allclose(pos, [0, 0, 0.1 + 0.3 + 0.25], atol=1e-9)
    d = e.make_data(np.array([np.pi / 2, 0.0]))  # shoulder +90 deg about y: the arm points along +x
    pos, _ = e.site_pose(d, e.arms["right"].ee_site_id)
    np.testing.assert_allclose(pos, [0.55, 0, 0.1], atol=1e-9)
