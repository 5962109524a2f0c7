"""Generate the shipped robot models (``robots/<name>/model.xml``) from kinematic tables.

Run ``python -m robots.build_models`` after changing a table; the generated MJCF files are
committed. Every number below is a published kinematic fact (SPEC §6, the manufacturers' public
models) or a documented choice of ours; no reference file is copied. Collision geometry is
primitive (capsules, boxes) sized to cover each link's reference mesh (checked by
``tests/test_robot_models.py`` against ``../shared/robots``).

Conventions: MJCF ``pos`` in metres in the parent body frame, ``quat`` ``[w, x, y, z]``.
Collision geoms live in geom group 3 (contype/conaffinity 1, so distance queries and mink's
collision avoidance see them) and the model disables contacts: self-collision is measured by
distance, never resolved by contact forces.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import quoteattr

import numpy as np

HERE = Path(__file__).resolve().parent
PI = np.pi


def rx(a: float) -> tuple[float, float, float, float]:
    return (float(np.cos(a / 2)), float(np.sin(a / 2)), 0.0, 0.0)


@dataclass
class Geom:
    kind: str  # "capsule" | "box" | "sphere"
    fromto: Sequence[float] | None = None
    size: Sequence[float] = ()
    pos: Sequence[float] = (0, 0, 0)
    quat: Sequence[float] | None = None
    rgba: str = "0.7 0.7 0.75 1"

    def xml(self, name: str = "") -> str:
        a = {"name": name, "type": self.kind, "group": "3", "contype": "1", "conaffinity": "1", "rgba": self.rgba}
        if self.fromto is not None:
            a["fromto"] = " ".join(f"{v:.6g}" for v in self.fromto)
        else:
            a["pos"] = " ".join(f"{v:.6g}" for v in self.pos)
        if self.quat is not None:
            a["quat"] = " ".join(f"{v:.8g}" for v in self.quat)
        a["size"] = " ".join(f"{v:.6g}" for v in self.size)
        return "<geom " + " ".join(f"{k}={quoteattr(v)}" for k, v in a.items()) + "/>"


@dataclass
class Body:
    name: str
    pos: Sequence[float] = (0, 0, 0)
    quat: Sequence[float] | None = None
    joint: str | None = None
    axis: Sequence[float] = (0, 0, 1)
    range: Sequence[float] | None = None
    slide: bool = False
    armature: float = 0.05
    damping: float = 0.5
    geoms: list[Geom] = field(default_factory=list)
    sites: list[tuple[str, Sequence[float]]] = field(default_factory=list)
    children: list["Body"] = field(default_factory=list)

    def xml(self, indent: int) -> str:
        pad = "  " * indent
        # gravcomp: the joint controllers compensate gravity (through the actuators, within their limits)
        attrs = f'name="{self.name}" pos="{" ".join(f"{v:.8g}" for v in self.pos)}" gravcomp="1"'
        if self.quat is not None:
            attrs += f' quat="{" ".join(f"{v:.10g}" for v in self.quat)}"'
        lines = [f"{pad}<body {attrs}>"]
        if self.joint:
            jt = "slide" if self.slide else "hinge"
            lines.append(f'{pad}  <joint name="{self.joint}" type="{jt}" axis="{" ".join(f"{v:g}" for v in self.axis)}" '
                         f'range="{self.range[0]:.6g} {self.range[1]:.6g}" limited="true" armature="{self.armature:g}" damping="{self.damping:g}" '
                         'actuatorgravcomp="true"/>')
        lines += [f"{pad}  {g.xml(f'{self.name}_col{k}')}" for k, g in enumerate(self.geoms)]
        lines += [f'{pad}  <site name="{n}" pos="{" ".join(f"{v:.8g}" for v in p)}" size="0.01" rgba="1 0.2 0.2 1" group="4"/>' for n, p in self.sites]
        lines += [c.xml(indent + 1) for c in self.children]
        lines.append(f"{pad}</body>")
        return "\n".join(lines)


def chain(bodies: list[Body]) -> Body:
    """Nest a list of bodies parent -> child; returns the first."""
    for parent, child in zip(bodies[:-1], bodies[1:]):
        parent.children.append(child)
    return bodies[0]


def cap(a, b, r, rgba="0.75 0.75 0.8 1") -> Geom:
    return Geom("capsule", fromto=(*a, *b), size=(r,), rgba=rgba)


def box(center, half, rgba="0.7 0.7 0.75 1", quat=None) -> Geom:
    return Geom("box", pos=center, size=half, quat=quat, rgba=rgba)


def parallel_gripper(prefix: str, stroke_per_finger: float, finger_len: float, tcp_depth: float, axis_open=(0, 1, 0),
                     along=(0, 0, 1)) -> list[Body]:
    """Two prismatic fingers opening along ``axis_open``; fingertips ``tcp_depth`` along ``along``."""
    along = np.asarray(along, float)
    opn = np.asarray(axis_open, float)
    tip = along * tcp_depth
    root = along * (tcp_depth - finger_len)
    fingers = []
    for side, sign in (("a", 1.0), ("b", -1.0)):
        centre = (root + tip) / 2 + sign * opn * 0.012
        half = np.abs(along) * finger_len / 2 + np.abs(opn) * 0.006 + np.abs(np.cross(along, opn)) * 0.011
        fingers.append(Body(f"{prefix}_finger_{side}", joint=f"{prefix}_finger_{side}_joint", axis=tuple(sign * opn), slide=True,
                            range=(0.0, stroke_per_finger), armature=0.01, damping=2.0,
                            geoms=[box(tuple(centre), tuple(half), rgba="0.25 0.25 0.28 1")]))
    return fingers


def add_arm_keys(order: list[str], key: dict[str, float], side: str, joints: list[str], values: Sequence[float],
                 finger_open: float) -> None:
    """Append one arm's joints (then its two fingers, open) to the keyframe order and values."""
    for j, v in zip(joints, values):
        order.append(j)
        key[j] = float(v)
    for f in (f"{side}_gripper_finger_a_joint", f"{side}_gripper_finger_b_joint"):
        order.append(f)
        key[f] = finger_open


def mjcf(name: str, root_bodies: list[Body], keyframe: dict[str, float], joint_order: list[str], comment: str) -> str:
    q = " ".join(f"{keyframe.get(j, 0.0):.6g}" for j in joint_order)
    bodies = "\n".join(b.xml(2) for b in root_bodies)
    return f"""<!-- {name}: generated by robots/build_models.py; do not edit by hand.
{comment}
-->
<mujoco model="{name}">
  <compiler angle="radian" inertiafromgeom="true" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 -9.81" integrator="implicitfast">
    <flag contact="disable"/>
  </option>
  <default>
    <geom density="1100"/>
  </default>
  <visual>
    <global offwidth="960" offheight="720"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.84" rgb2="0.72 0.72 0.75" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0.5 0 2.5" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="-1 1 2" dir="0.5 -0.5 -1" diffuse="0.4 0.4 0.4"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="grid" contype="0" conaffinity="0" group="1"/>
{bodies}
  </worldbody>
  <keyframe>
    <key name="home" qpos="{q}"/>
  </keyframe>
</mujoco>
"""


# --------------------------------------------------------------------------------------------
# RealMan dual RM75 (modified DH, SPEC §6) with Robotiq 2F-85-like grippers
# --------------------------------------------------------------------------------------------
RM75_D = [0.2405, 0.0, 0.256, 0.0, 0.210, 0.0, 0.144]
RM75_ALPHA = [0.0, -PI / 2, PI / 2, -PI / 2, PI / 2, -PI / 2, PI / 2]
RM75_LIMITS = [3.106, 2.2689, 3.106, 2.356, 3.106, 2.234, 6.28]
RM75_TCP = 0.155  # flange -> fingertip centre of a 2F-85 with its coupling (m, along flange z)
# capsules covering RealMan's link meshes, in each link's frame (coverage checked by tests/test_robot_models.py)
RM75_GEOMS = {
    "base_link": [cap((0, 0, 0.0), (0, 0, 0.10), 0.062)],
    "link_1": [cap((0, 0, -0.10), (0, 0, 0.0), 0.05), cap((0, 0, 0), (0, -0.03, 0), 0.05)],
    "link_2": [cap((0, 0, 0.0), (0, -0.15, 0), 0.05)],
    "link_3": [cap((0, 0, -0.10), (0, 0, 0.0), 0.048), cap((0, 0, 0), (0, -0.03, 0), 0.048)],
    "link_4": [cap((0, 0, 0.0), (0, -0.125, 0), 0.045)],
    "link_5": [cap((0, 0, -0.08), (0, 0, 0.0), 0.040), cap((0, 0, 0), (0, -0.025, 0), 0.040)],
    "link_6": [cap((0, 0, 0.0), (0, -0.11, 0), 0.04)],
    "link_7": [cap((0, 0, -0.02), (0, 0, 0.0), 0.045)],
}


def rm75_arm(side: str, base_pos, base_quat) -> Body:
    p = f"{side}_"
    links = [Body(f"{p}base_link", pos=base_pos, quat=base_quat, geoms=list(RM75_GEOMS["base_link"]))]
    for i in range(7):
        a = RM75_ALPHA[i]
        pos = (0.0, -np.sin(a) * RM75_D[i], np.cos(a) * RM75_D[i])
        links.append(Body(f"{p}link_{i + 1}", pos=pos, quat=rx(a), joint=f"{p}joint_{i + 1}", axis=(0, 0, 1),
                          range=(-RM75_LIMITS[i], RM75_LIMITS[i]), armature=0.1 if i < 4 else 0.05,
                          geoms=list(RM75_GEOMS[f"link_{i + 1}"])))
    hand = Body(f"{p}gripper", pos=(0, 0, 0), geoms=[cap((0, 0, 0.0), (0, 0, 0.09), 0.045, rgba="0.2 0.2 0.22 1"),
                                                      box((0, 0, 0.075), (0.02, 0.055, 0.02), rgba="0.2 0.2 0.22 1")],
                sites=[(f"{p}flange", (0, 0, 0)), (f"{p}tcp", (0, 0, RM75_TCP))])
    hand.children += parallel_gripper(f"{p}gripper", 0.0425, 0.05, RM75_TCP + 0.005)
    links[-1].children.append(hand)
    return chain(links)


# Mount (our choice, the authors' is unpublished): both arms upright on the table top, bases 0.50 m
# apart (y = +-0.25) at x = 0; the table top is z = 0 of the robot frame. Home: TCP 0.35 m in front
# of the bases, 0.35 m above the table, 5 cm inboard, tool 30 deg forward of straight down -- chosen
# by a search over home TCPs for the most room (tests/test_robot_room.py sweeps it: >= 0.20 m along
# +-x, +-y, +-z at home orientation, no joint limit, collision or singularity in the way).
RM75_BASE_Y = 0.25
RM75_RISER = 0.15  # arm bases stand on a riser this high above the table top (m)
RM75_HOME_TCP = (0.35, 0.20, 0.35)  # left arm; right mirrored in y (m, robot frame; table top z = 0)
RM75_HOME_TILT = np.radians(30.0)  # tool axis tilted forward from straight down
# the authors' home (SPEC §6), for the named "paper" home; it only makes sense on their (unpublished) mount
RM75_PAPER_HOME = {"left": [0.045, -2.149, -1.145, 1.352, -0.586, 1.940, -0.548],
                   "right": [-0.045, -2.149, 1.145, 1.352, 0.586, 1.940, -1.511]}


def home_candidates(xml: str, site: str, joints: list[str], target_pos, target_wxyz, seeds, *,
                    random_seeds: int = 0) -> list[tuple[float, float, np.ndarray]]:
    """Distinct joint solutions putting ``site`` at the target pose, as ``(margin to the nearest
    joint limit (rad), smallest singular value of the site's 6 x n Jacobian, q)``, most manipulable
    first. From ``seeds`` plus ``random_seeds`` uniform ones (seeded deterministically); each by
    least squares on position (m) and orientation error (rad, weighted 0.3 m/rad) plus a small pull
    towards mid-range."""
    import mujoco
    from scipy.optimize import least_squares

    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints]
    adr = [m.jnt_qposadr[j] for j in jid]
    dof = [m.jnt_dofadr[j] for j in jid]
    lo, hi = m.jnt_range[jid, 0], m.jnt_range[jid, 1]
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    target_wxyz = np.asarray(target_wxyz, float)

    def residual(q):
        d.qpos[adr] = q
        mujoco.mj_kinematics(m, d)
        cur = np.empty(4)
        mujoco.mju_mat2Quat(cur, d.site_xmat[sid])
        err = np.empty(3)
        mujoco.mju_subQuat(err, target_wxyz, cur)
        return np.concatenate([d.site_xpos[sid] - target_pos, 0.3 * err, 1e-3 * (q - (lo + hi) / 2) / (hi - lo)])

    def smallest_singular(q):
        d.qpos[adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, sid)
        return float(np.linalg.svd(np.vstack([jp, jr])[:, dof], compute_uv=False)[min(5, len(dof) - 1)])

    rng = np.random.default_rng(0)
    starts = list(seeds) + [lo + (hi - lo) * (0.15 + 0.7 * rng.random(len(lo))) for _ in range(random_seeds)]
    found: list[tuple[float, float, np.ndarray]] = []
    for seed in starts:
        sol = least_squares(residual, seed, bounds=(lo, hi))
        if np.linalg.norm(residual(sol.x)[:6]) < 1e-4 and not any(np.abs(sol.x - f[2]).max() < 0.05 for f in found):
            found.append((float(np.min(np.minimum(sol.x - lo, hi - sol.x))), smallest_singular(sol.x), sol.x))
    if not found:
        raise RuntimeError(f"no home found for {site} at {target_pos}")
    return sorted(found, key=lambda f: (-round(f[1], 3), -f[0]))


def solve_home(xml: str, site: str, joints: list[str], target_pos, target_wxyz, seeds) -> list[float]:
    """The candidate with the largest margin to the joint limits (a non-redundant arm)."""
    best = max(home_candidates(xml, site, joints, target_pos, target_wxyz, seeds), key=lambda f: f[0])
    return [round(float(v), 6) for v in best[2]]


def _clearance_at_home(name: str, xml: str) -> float:
    """Smallest self-collision distance (m) of robot ``name`` built as ``xml`` (loaded as the
    pipeline loads it, from a temporary folder)."""
    import tempfile

    import yaml

    from vista_core.embodiment import load_embodiment

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / name
        folder.mkdir()
        (folder / "model.xml").write_text(xml)
        (folder / "embodiment.yaml").write_text(yaml.safe_dump(SPECS[name](), sort_keys=False))
        emb = load_embodiment(folder)
        return float(emb.min_pair_distance(emb.make_data(), cutoff=1.0)[0])


def build_rm75(home: dict[str, list[float]] | None = None) -> str:
    if home is None:
        zero = build_rm75({"left": [0.0] * 7, "right": [0.0] * 7})
        # rotation about y by (pi - tilt): tool z = (sin tilt, 0, -cos tilt), fingers opening along y
        half = (np.pi - RM75_HOME_TILT) / 2
        down = (float(np.cos(half)), 0.0, float(np.sin(half)), 0.0)
        seeds = [np.array(v) for v in ([0, 0.6, 0, 1.6, 0, 0.9, 0], [0, -0.6, 0, -1.6, 0, -0.9, 0], [0.5, 0.8, -0.5, 1.2, 0.3, 1.0, 0],
                                        [-0.5, -0.8, 0.5, -1.2, -0.3, -1.0, 0])]
        x, y, z = RM75_HOME_TCP
        # of the redundant arm's postures at this TCP: the most manipulable one that is >= 0.3 rad from
        # every joint limit and >= 45 mm from every self-collision pair (where s_sr starts to drop); a
        # posture near a singularity makes every demonstration look velocity-limited. The right arm is
        # the mirror image (joints 1, 3, 5, 7 negated).
        for margin, _, q in home_candidates(zero, "left_tcp", [f"left_joint_{i}" for i in range(1, 8)], (x, y, z), down, seeds,
                                            random_seeds=200):
            mirror = q * np.array([-1, 1, -1, 1, -1, 1, -1])
            home = {"left": [round(float(v), 6) for v in q], "right": [round(float(v), 6) for v in mirror]}
            if margin >= 0.3 and _clearance_at_home("rm75", build_rm75(home)) >= 0.045:
                break
        else:
            raise RuntimeError("no rm75 home with 0.3 rad joint margin and 45 mm clearance")
    plate = Body("mount_plate", pos=(0, 0, 0), geoms=[box((-0.05, 0, RM75_RISER / 2), (0.12, 0.40, RM75_RISER / 2), rgba="0.35 0.35 0.4 1")])
    left = rm75_arm("left", (0, RM75_BASE_Y, RM75_RISER), None)
    right = rm75_arm("right", (0, -RM75_BASE_Y, RM75_RISER), None)
    plate.children += [left, right]
    order, key = [], {}
    for side in ("left", "right"):
        add_arm_keys(order, key, side, [f"{side}_joint_{i + 1}" for i in range(7)], home[side], 0.0425)
    return mjcf("rm75", [plate], key, order,
                "RealMan dual RM75 (7-DoF, modified DH d=[0.2405,0,0.256,0,0.210,0,0.144], alpha=[0,-pi/2,pi/2,-pi/2,pi/2,-pi/2,pi/2])\n"
                "with Robotiq 2F-85-like parallel grippers (85 mm stroke, TCP 0.155 m beyond the flange).\n"
                "Mount: both arms upright on a 0.15 m riser on the table top (z = 0), bases at y = +-0.25 m.\n"
                "Home (solved at build time): TCP at (0.45, +-0.25, 0.25) m, tool axis 30 deg forward of straight down,\n"
                "joints as far from their limits as possible.")


# --------------------------------------------------------------------------------------------
# ARX AC One: two ARX X5 6-DoF arms on a torso (offsets of arx5-interface's X5.urdf, MIT)
# --------------------------------------------------------------------------------------------
# Joint frames without the URDF's two x-flips (joint3/joint6 rpy = -pi): axes as in SPEC §6
# (j1 z, j2 y, j3 -y, j4 -y, j5 -z, j6 x); link6 keeps the URDF's orientation.
X5_OFFSETS = [(0, 0, 0.0603), (0.02, 0, 0.0402), (-0.264, 0, 0), (0.245, 0, 0.056), (0.06575, 0.001, 0.0825), (0.02845, 0, -0.0825)]
X5_AXES = [(0, 0, 1), (0, 1, 0), (0, -1, 0), (0, -1, 0), (0, 0, -1), (1, 0, 0)]
X5_LIMITS = [(-2.094, PI), (0.0, 3.665), (0.0, 3.24), (-1.671, 1.671), (-1.671, 1.671), (-2.094, 2.094)]
X5_TCP = 0.1424  # gripper centre beyond link6 along its x axis (SPEC §6)
X5_PAPER_HOME = [0.0, 0.652, 0.221, 0.433, 0.0, 0.0]  # the authors' home (SPEC §6): the named "paper" home
# ours: TCP 0.40 m in front of the torso, 0.15 m above the table (z = 0.90), in front of each base,
# gripper pointing forward and 30 deg down -- the authors' folded home leaves 7-8 cm of room
# backwards and downwards; this one >= 0.25 m every way (the room sweep, tests/test_robot_room.py)
ACONE_HOME_TCP = (0.40, 0.25, 0.90)
ACONE_HOME_TILT = np.radians(30.0)
X5_RADII = [0.035, 0.035, 0.03, 0.028, 0.028]  # capsule radius of link1..link5 (link6 is the gripper)


def x5_geoms(i: int) -> list[Geom]:
    """Link i+1 spans from its joint to the next joint's origin."""
    if i >= 5:
        return []
    return [cap((0, 0, 0), X5_OFFSETS[i + 1], X5_RADII[i])]


ACONE_TORSO_Z = 0.80  # torso body height above the floor (m); table top 0.75 m


def x5_arm(side: str, base_pos) -> Body:
    p = f"{side}_"
    links = [Body(f"{p}base_link", pos=base_pos, geoms=[cap((0, 0, -0.01), X5_OFFSETS[0], 0.045)])]
    for i in range(6):
        links.append(Body(f"{p}link{i + 1}", pos=X5_OFFSETS[i], joint=f"{p}joint{i + 1}", axis=X5_AXES[i], range=X5_LIMITS[i],
                          armature=0.05 if i < 3 else 0.02, geoms=x5_geoms(i)))
    hand = Body(f"{p}gripper", geoms=[cap((0.035, 0, 0), (0.085, 0, 0), 0.03, rgba="0.2 0.2 0.22 1")],
                sites=[(f"{p}flange", (0, 0, 0)), (f"{p}tcp", (X5_TCP, 0, 0))])
    hand.children += parallel_gripper(f"{p}gripper", 0.044, 0.06, X5_TCP + 0.005, axis_open=(0, 1, 0), along=(1, 0, 0))
    links[-1].children.append(hand)
    return chain(links)


def build_acone(home: dict[str, list[float]] | None = None) -> str:
    if home is None:
        zero = build_acone({"left": [0.0, 1.0, 1.0, 0.0, 0.0, 0.0], "right": [0.0, 1.0, 1.0, 0.0, 0.0, 0.0]})
        # rotation about y by the tilt: tool x (link6 x) = (cos tilt, 0, -sin tilt)
        down = (float(np.cos(ACONE_HOME_TILT / 2)), 0.0, float(np.sin(ACONE_HOME_TILT / 2)), 0.0)
        seeds = [np.array(X5_PAPER_HOME), np.array([0.0, 1.4, 0.8, 0.1, 0.0, 0.0]), np.array([0.0, 1.0, 0.5, 0.3, 0.0, 0.0])]
        x, y, z = ACONE_HOME_TCP
        home = {side: solve_home(zero, f"{side}_tcp", [f"{side}_joint{i}" for i in range(1, 7)], (x, sign * y, z), down, seeds)
                for side, sign in (("left", 1.0), ("right", -1.0))}
    base = Body("base_link", pos=(0, 0, 0), geoms=[box((-0.05, 0, 0.25), (0.25, 0.25, 0.25), rgba="0.3 0.3 0.33 1")])
    torso = Body("torso", pos=(0, 0, ACONE_TORSO_Z), geoms=[box((-0.08, 0, -0.25), (0.07, 0.17, 0.25), rgba="0.35 0.35 0.4 1")])
    base.children.append(torso)
    torso.children += [x5_arm("left", (-0.016, 0.25, -0.035)), x5_arm("right", (-0.016, -0.25, -0.035))]
    order, key = [], {}
    for side in ("left", "right"):
        add_arm_keys(order, key, side, [f"{side}_joint{i + 1}" for i in range(6)], home[side], 0.044)
    return mjcf("acone", [base], key, order,
                "ARX AC One: dual ARX X5 6-DoF arms (link offsets of arx5-interface's X5.urdf) on a torso at 0.80 m;\n"
                "arm bases at (-0.016, +-0.25, -0.035) m from the torso body; parallel grippers 0-0.044 m per finger.")


# --------------------------------------------------------------------------------------------
# Galaxea R1 Pro: fixed base, 4-DoF torso, two 7-DoF arms (offsets of Galaxea's public URDF)
# --------------------------------------------------------------------------------------------
R1_TORSO = [  # (name, pos, axis, range)
    ("torso_joint1", (-0.079032, 0, 0.34265), (0, 1, 0), (-1.1345, 1.8326)),
    ("torso_joint2", (0, 0, 0.4), (0, 1, 0), (-2.7925, 2.5307)),
    ("torso_joint3", (0, 0.0001005, 0.3), (0, -1, 0), (-1.8326, 1.5708)),
    ("torso_joint4", (0, -0.00010015, 0.09962), (0, 0, 1), (-3.0543, 3.0543)),
]
R1_ARM = {  # per side: base offset in torso_link4, then 7 (pos, axis, range)
    "left": ((-0.00048618, 0.097234, 0.30302), [
        ((0, 0.0735, 0), (0, 1, 0), (-4.4506, 1.3090)),
        ((0.025012, 0.081265, 0), (1, 0, 0), (-0.1745, PI)),
        ((-0.025012, 0, -0.1155), (0, 0, 1), (-2.356196, 2.356196)),
        ((0, 0.035065, -0.1945), (0, 1, 0), (-1.7453, 0.3491)),
        ((0, -0.035065, -0.095), (0, 0, 1), (-2.356196, 2.356196)),
        ((0, -0.028, -0.16305), (0, 1, 0), (-1.047198, 1.047198)),
        ((0.0295, 0.028, 0), (1, 0, 0), (-1.5708, 1.5708)),
    ]),
    "right": ((-0.00048706, -0.097236, 0.30302), [
        ((0, -0.0735, 0), (0, 1, 0), (-4.4506, 1.3090)),
        ((0.023988, -0.081265, 0), (1, 0, 0), (-PI, 0.1745)),
        ((-0.023988, 0, -0.1155), (0, 0, 1), (-2.356196, 2.356196)),
        ((0, 0.035058, -0.1945), (0, 1, 0), (-1.7453, 0.3491)),
        ((0, -0.035058, -0.095), (0, 0, 1), (-2.356196, 2.356196)),
        ((0, 0.028001, -0.16305), (0, 1, 0), (-1.047198, 1.047198)),
        ((0.0295, -0.028001, 0), (1, 0, 0), (-1.5708, 1.5708)),
    ]),
}
R1_GRIPPER = (-0.0295, 0, -0.16065)  # *_gripper_link in arm_link7 (SPEC §6)
R1_TCP_DEPTH = 0.07  # fingertip centre below *_gripper_link along its -z (m), our choice
R1_HOME_TORSO = [-0.55, 1.45, 0.9, 0.0]  # the authors' torso home (SPEC §6), kept: base CoM inside the wheels
R1_PAPER_HOME_ARM = [0.0, 0.0, 0.0, -1.5706, 0.0, 0.0, 0.0]  # the authors' arm home: the named "paper" home
# ours (left arm; the right arm mirrored: joints about x and z negated): found by a search in joint space
# for the most room -- the authors' home leaves 6-7 cm backwards and upwards; the R1 Pro's arm (wrist
# pitch only +-60 deg) allows about 0.18 m every way at best, with the elbow a little out to the side
R1_HOME_ARM_LEFT = [-0.0513, 0.8599, -0.154, -1.3775, 1.1489, 0.3413, -0.644]
R1_MIRROR = np.array([1, -1, -1, 1, -1, 1, -1])
# boxes equal to Galaxea's box collision meshes (link frame, centre/half extents)
R1_BOXES: dict[str, list[Geom]] = {  # centre, half extents, quat wxyz (link frame)
    "base_link": [box((-0.06432, -0.00242, 0.21267), (0.16892, 0.157, 0.09596), quat=(0.036203, -0.703029, -0.710175, -0.009503))],
    "torso_link1": [box((0.00082, -0.00105, 0.19716), (0.03125, 0.04425, 0.13123))],
    "torso_link2": [box((0.00264, -0.00434, 0.15105), (0.03125, 0.04575, 0.10625))],
    "torso_link3": [box((0.0, -0.00375, 0.03123), (0.03139, 0.03345, 0.04681))],
    "torso_link4": [box((0.01232, 0.0, 0.21018), (0.11243, 0.0871, 0.05272), quat=(0.692293, -0.0, -0.721616, 1e-06))],
    "left_arm_base_link": [box((0.00134, 0.03414, 0.0), (0.03093, 0.01838, 0.032))],
    "left_arm_link1": [box((0.00035, 0.07172, 0.00052), (0.01225, 0.03292, 0.02518))],
    "left_arm_link2": [box((-0.02526, -0.00339, -0.02036), (0.02716, 0.02871, 0.037))],
    "left_arm_link3": [box((-8e-05, 9e-05, -0.10003), (0.06347, 0.02381, 0.02312), quat=(0.510906, -0.48885, -0.510906, -0.488851))],
    "left_arm_link4": [box((0.00071, -0.03518, -0.0436), (0.02135, 0.02242, 0.03762))],
    "left_arm_link5": [box((0.0, -0.00412, -0.07626), (0.05435, 0.02047, 0.02039), quat=(0.707093, -0.00447, 0.707088, -0.005109))],
    "left_arm_link6": [box((0.00064, 0.02565, -0.00034), (0.01463, 0.01588, 0.01475))],
    "left_arm_link7": [box((-0.0223, 0.0, -0.04294), (0.03013, 0.0163, 0.015), quat=(0.468632, -0.468501, 0.529645, 0.529498))],
    "left_gripper_link": [box((0.0, -0.0, 0.03046), (0.027, 0.01916, 0.015), quat=(0.501942, 0.501944, -0.49805, -0.498049))],
    "right_arm_base_link": [box((-0.00134, -0.03414, 0.0), (0.03093, 0.01838, 0.032))],
    "right_arm_link1": [box((-0.00035, -0.07172, 0.00052), (0.01225, 0.03292, 0.02518))],
    "right_arm_link2": [box((-0.02375, 0.00356, -0.02065), (0.02716, 0.02871, 0.03706))],
    "right_arm_link3": [box((-8e-05, 8e-05, -0.10003), (0.06347, 0.02381, 0.02312), quat=(0.48885, 0.510906, -0.488851, 0.510906))],
    "right_arm_link4": [box((0.00067, -0.03516, -0.04508), (0.02136, 0.02242, 0.03762))],
    "right_arm_link5": [box((4e-05, 0.0045, -0.08742), (0.04678, 0.02058, 0.02039), quat=(0.707392, 0.010897, 0.706727, -0.003872))],
    "right_arm_link6": [box((0.00064, -0.02565, -0.00034), (0.01463, 0.01588, 0.01475))],
    "right_arm_link7": [box((-0.02216, 2e-05, -0.04294), (0.03013, 0.01631, 0.01496), quat=(0.529469, -0.529587, -0.468993, -0.468237))],
    "right_gripper_link": [box((0.0, -0.0, 0.03046), (0.027, 0.01916, 0.015), quat=(0.501942, 0.501944, -0.49805, -0.498049))],
}


def build_r1pro() -> str:
    base = Body("base_link", geoms=list(R1_BOXES.get("base_link", [])))
    links = []
    for i, (name, pos, axis, rng) in enumerate(R1_TORSO):
        links.append(Body(f"torso_link{i + 1}", pos=pos, joint=name, axis=axis, range=rng, armature=0.2,
                          geoms=list(R1_BOXES.get(f"torso_link{i + 1}", []))))
    chain([base] + links)
    torso4 = links[-1]
    for side, (bpos, joints) in R1_ARM.items():
        p = f"{side}_arm_"
        arm = [Body(f"{p}base_link", pos=bpos, geoms=list(R1_BOXES.get(f"{p}base_link", [])))]
        for i, (pos, axis, rng) in enumerate(joints):
            arm.append(Body(f"{p}link{i + 1}", pos=pos, joint=f"{p}joint{i + 1}", axis=axis, range=rng,
                            armature=0.08 if i < 4 else 0.03, geoms=list(R1_BOXES.get(f"{p}link{i + 1}", []))))
        hand = Body(f"{side}_gripper_link", pos=R1_GRIPPER, geoms=list(R1_BOXES.get(f"{side}_gripper_link", [])),
                    sites=[(f"{side}_flange", (0, 0, 0)), (f"{side}_tcp", (0, 0, -R1_TCP_DEPTH))])
        hand.children += parallel_gripper(f"{side}_gripper", 0.05, 0.05, R1_TCP_DEPTH + 0.005, axis_open=(0, 1, 0), along=(0, 0, -1))
        arm[-1].children.append(hand)
        torso4.children.append(chain(arm))
    order = [n for n, *_ in R1_TORSO]
    key = dict(zip(order, R1_HOME_TORSO))
    for side in ("left", "right"):
        arm_home = np.array(R1_HOME_ARM_LEFT) * (R1_MIRROR if side == "right" else 1)
        add_arm_keys(order, key, side, [f"{side}_arm_joint{i + 1}" for i in range(7)], arm_home, 0.05)
    return mjcf("r1pro", [base], key, order,
                "Galaxea R1 Pro with the base fixed: 4-DoF torso + two 7-DoF arms (offsets of Galaxea's public URDF,\n"
                "Apache-2.0), box collision geometry equal to Galaxea's collision boxes, parallel grippers 0-0.05 m per finger.")


BUILDERS = {"rm75": build_rm75, "acone": build_acone, "r1pro": build_r1pro}


# --------------------------------------------------------------------------------------------
# embodiment.yaml: arms, limits, controller, collision groups, alignment
# --------------------------------------------------------------------------------------------
def _fingers(side: str) -> list[str]:
    return [f"{side}_gripper_finger_a_joint", f"{side}_gripper_finger_b_joint"]


def _finger_bodies(side: str) -> list[str]:
    return [f"{side}_gripper_finger_a", f"{side}_gripper_finger_b"]


def _arm_spec(side: str, joints: list[str], stroke: float) -> dict:
    return {"joints": joints, "ee_site": f"{side}_tcp", "flange_site": f"{side}_flange",
            "gripper": {"joints": _fingers(side), "scale": 0.5, "offset": 0.0, "max_width_m": 2 * stroke}}


def _collision(groups: dict[str, list[str]], arm_groups=("left_arm", "right_arm"), others=(), min_joint_gap: int = 3) -> dict:
    pairs = [list(arm_groups)] + [[a, a] for a in arm_groups] + [[a, o] for a in arm_groups for o in others]
    excl = [_finger_bodies(s) for s in ("left", "right")]  # the two fingers of one hand touch when closed
    # bodies fewer than 3 joints apart (a wrist, a shoulder and its mount) are close by design
    return {"groups": groups, "pairs": pairs, "exclude_bodies": excl, "min_joint_gap": min_joint_gap}


def spec_rm75() -> dict:
    arms = {s: _arm_spec(s, [f"{s}_joint_{i}" for i in range(1, 8)], 0.0425) for s in ("left", "right")}
    vel = {f"{s}_joint_{i}": (3.14 if i <= 2 else 3.92) for s in ("left", "right") for i in range(1, 8)}
    vel.update({j: 0.15 for s in ("left", "right") for j in _fingers(s)})
    ctrl = []
    for joints, kp, kv, f in (([1, 2], 3000, 150, 60), ([3, 4], 1500, 75, 30), ([5, 6, 7], 400, 20, 10)):
        ctrl.append({"joints": [f"{s}_joint_{i}" for s in ("left", "right") for i in joints], "kp": kp, "kv": kv, "force_limit": f})
    ctrl.append({"joints": _fingers("left") + _fingers("right"), "kp": 300, "kv": 20, "force_limit": 40})
    groups = {"base": ["mount_plate", "left_base_link", "right_base_link"]}
    for s in ("left", "right"):
        groups[f"{s}_arm"] = [f"{s}_link_{i}" for i in range(1, 8)] + [f"{s}_gripper"] + _finger_bodies(s)
    return {"name": "rm75", "description": "RealMan dual RM75 (2 x 7-DoF) with Robotiq 2F-85-like grippers, upright on a 0.15 m riser",
            "model": "model.xml", "arms": arms, "velocity_limits": vel, "controller": ctrl,
            "collision": _collision(groups, others=("base",)), "table_height_m": 0.0,
            "alignment": {"axes_wxyz": [1, 0, 0, 0], "base_offset_m": [0, 0, 0], "single_arm": "right"},
            "homes": {"paper": {"description": "the authors' published home (SPEC §6); on this mount it puts each gripper "
                                               "0.2 m inboard of its own base, pointing down",
                                "home": {f"{s}_joint_{i + 1}": v for s in ("left", "right") for i, v in enumerate(RM75_PAPER_HOME[s])}}},
            "sources": "kinematics: RealMan RM75-B modified DH (Apache-2.0); gripper: Robotiq 2F-85 stroke; mount and home: ours"}


def spec_acone() -> dict:
    arms = {s: _arm_spec(s, [f"{s}_joint{i}" for i in range(1, 7)], 0.044) for s in ("left", "right")}
    vel = {f"{s}_joint{i}": (3.0 if i <= 3 else 5.0) for s in ("left", "right") for i in range(1, 7)}
    vel.update({j: 0.1 for s in ("left", "right") for j in _fingers(s)})
    ctrl = [{"joints": [f"{s}_joint{i}" for s in ("left", "right") for i in (1, 2, 3)], "kp": 800, "kv": 40, "force_limit": 30},
            {"joints": [f"{s}_joint{i}" for s in ("left", "right") for i in (4, 5, 6)], "kp": 200, "kv": 10, "force_limit": 10},
            {"joints": _fingers("left") + _fingers("right"), "kp": 300, "kv": 20, "force_limit": 40}]
    groups = {"torso": ["base_link", "torso", "left_base_link", "right_base_link"]}
    for s in ("left", "right"):
        groups[f"{s}_arm"] = [f"{s}_link{i}" for i in range(1, 7)] + [f"{s}_gripper"] + _finger_bodies(s)
    return {"name": "acone", "description": "ARX AC One: two ARX X5 6-DoF arms on a torso, parallel grippers",
            "model": "model.xml", "arms": arms, "velocity_limits": vel, "controller": ctrl,
            # the authors' folded home puts the X5 wrist over its shoulder: on this 6-DoF arm only
            # bodies >= 4 joints apart are checked within an arm (link1-link4 is a fixed near pair)
            "collision": _collision(groups, others=("torso",), min_joint_gap=4), "table_height_m": 0.75,
            "alignment": {"axes_wxyz": [1, 0, 0, 0], "base_offset_m": [0, 0, 0], "single_arm": "right"},
            "homes": {"paper": {"description": "the authors' published home per arm [0, 0.652, 0.221, 0.433, 0, 0] (SPEC §6)",
                                "home": {f"{s}_joint{i + 1}": v for s in ("left", "right") for i, v in enumerate(X5_PAPER_HOME)}}},
            "sources": "kinematics: arx5-interface X5.urdf (MIT); limits, speeds and home: SPEC §6"}


def spec_r1pro() -> dict:
    arms = {s: _arm_spec(s, [f"{s}_arm_joint{i}" for i in range(1, 8)], 0.05) for s in ("left", "right")}
    torso = [n for n, *_ in R1_TORSO]
    vel = {j: 1.5 for j in torso}
    vel.update({f"{s}_arm_joint{i}": (3.0 if i <= 4 else 5.0) for s in ("left", "right") for i in range(1, 8)})
    vel.update({j: 0.25 for s in ("left", "right") for j in _fingers(s)})
    ctrl = [{"joints": torso, "kp": 5000, "kv": 300, "force_limit": 100}]
    for joints, kp, kv, f in (([1, 2], 2000, 100, 55), ([3, 4], 1000, 50, 25), ([5, 6, 7], 400, 20, 18)):
        ctrl.append({"joints": [f"{s}_arm_joint{i}" for s in ("left", "right") for i in joints], "kp": kp, "kv": kv, "force_limit": f})
    ctrl.append({"joints": _fingers("left") + _fingers("right"), "kp": 300, "kv": 20, "force_limit": 40})
    groups = {"base": ["base_link"], "torso": [f"torso_link{i}" for i in range(1, 5)]}
    for s in ("left", "right"):
        groups[f"{s}_arm"] = [f"{s}_arm_base_link"] + [f"{s}_arm_link{i}" for i in range(1, 8)] + [f"{s}_gripper_link"] + _finger_bodies(s)
    return {"name": "r1pro", "description": "Galaxea R1 Pro, base fixed: 4-DoF torso + two 7-DoF arms, parallel grippers",
            # whole-body: the torso moves with the arms (1.5 rad/s), as the robot does; its posture pulled to home
            "model": "model.xml", "arms": arms, "extra_joints": torso, "ik_joints": list(torso), "velocity_limits": vel, "controller": ctrl,
            "collision": _collision(groups, others=("torso", "base")), "table_height_m": 0.75,
            "alignment": {"axes_wxyz": [1, 0, 0, 0], "base_offset_m": [0, 0, 0], "single_arm": "right"},
            "homes": {"paper": {"description": "the authors' published home: torso [-0.55, 1.45, 0.9, 0], arms [0, 0, 0, -1.5706, 0, 0, 0] "
                                               "(SPEC §6)",
                                "home": {f"{s}_arm_joint{i + 1}": v for s in ("left", "right") for i, v in enumerate(R1_PAPER_HOME_ARM)}}},
            "sources": "kinematics and collision boxes: Galaxea R1 Pro URDF (Apache-2.0); limits, speeds and home: SPEC §6"}


SPECS = {"rm75": spec_rm75, "acone": spec_acone, "r1pro": spec_r1pro}


def main() -> None:
    import yaml

    for name, build in BUILDERS.items():
        out = HERE / name / "model.xml"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(build())
        spec = HERE / name / "embodiment.yaml"
        spec.write_text(f"# {name}: generated by robots/build_models.py (edit the tables there, then re-run)\n"
                        + yaml.safe_dump(SPECS[name](), sort_keys=False, width=120))
        print(out, spec)


if __name__ == "__main__":
    main()
