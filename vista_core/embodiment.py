"""Embodiments: a robot model (MJCF, or URDF) plus a short YAML spec, validated on load (:mod:`vista_core.settings`).

A robot folder holds ``model.xml`` (or the file ``model`` names) and ``embodiment.yaml``. The
YAML is the one source of truth for what MuJoCo models do not carry: which joints form each arm
and its end-effector site, joint velocity limits, the joint-level position controller (gains and
force limits -- position actuators are added to the compiled model from it), the gripper width
-> joint mapping, self-collision groups, and how a UMI trajectory is placed on the robot.

Frames and units: the robot frame is the model's world frame (z up, x forward, metres).
Quaternions here follow MuJoCo, ``[w, x, y, z]``. Angles in radians, speeds in rad/s, forces in N
or N·m.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Any, Literal, Sequence

import numpy as np
import yaml

from vista_core.settings import Settings, setting

SPEC_FILE = "embodiment.yaml"
#: libyaml's safe loader where PyYAML has it: the same documents, a reference robot's spec in ~1 ms
#: instead of 6-8 ms (and ~30 ms for the first in a process, the pure-Python scanner's set-up)
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class GripperSpec(Settings):
    """Parallel gripper: each finger joint's position = ``scale * width + offset`` (width in m)."""

    joints: list[str]
    scale: float = 0.5
    offset: float = 0.0
    max_width_m: float = setting(gt=0)


class ArmSpec(Settings):
    """One arm. For models without sites (URDF), ``ee_body`` + ``ee_offset_m`` place the site."""

    joints: list[str] = setting(min_length=1)
    ee_site: str
    ee_body: str | None = setting(None, description="add the ee site to this body (URDF models have no sites)")
    ee_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    flange_site: str | None = None
    gripper: GripperSpec | None = None


class ControllerGroup(Settings):
    """Joint-level position servo for a group of joints: ``tau = kp (q* - q) - kv qdot``, clipped."""

    joints: list[str]
    kp: float = setting(gt=0, description="N·m/rad (N/m for prismatic)")
    kv: float = setting(ge=0, description="N·m·s/rad")
    force_limit: float = setting(gt=0, description="N·m (N for prismatic)")


class CollisionSpec(Settings):
    """Self-collision set: every geom pair between two listed groups (or inside one group), minus
    pairs of bodies that are adjacent in the kinematic tree, pairs fewer than ``min_joint_gap``
    joints apart (a wrist's or shoulder's links are close by construction, as SRDFs disable), and
    the listed exclusions."""

    groups: dict[str, list[str]] = setting(description="group -> body names (their geoms join the group)")
    pairs: list[tuple[str, str]] = setting(description="group pairs to check; (g, g) checks within a group")
    exclude_bodies: list[tuple[str, str]] = setting(default_factory=list)
    min_joint_gap: int = setting(1, ge=1, description="skip body pairs fewer joints apart than this (1 = adjacent only)")


class AlignmentSpec(Settings):
    """How a relative UMI trajectory is placed on this robot (see SPEC §5).

    The demonstration pose relative to its first sample is applied at the arm's home TCP:
    position offsets are added in the robot frame after rotating by ``axes_wxyz`` (UMI tracking
    frame -> robot frame); rotations are left-multiplied likewise. ``base_offset_m`` shifts the
    start point from the home TCP.
    """

    axes_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    base_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    single_arm: str = "right"


class NamedHome(Settings):
    """An alternative home (for example the authors' published one), selectable by name so a
    published setting can be reproduced; joints not listed keep the default home."""

    home: dict[str, float] = setting(description="joint -> position (rad or m)")
    description: str = ""


class EmbodimentSpec(Settings):
    name: str
    description: str = ""
    model: str = "model.xml"
    arms: dict[Literal["left", "right"], ArmSpec]
    extra_joints: list[str] = setting(default_factory=list, description="actuated joints besides the arms' (torso)")
    ik_joints: list[str] = setting(default_factory=list,
                                   description="of extra_joints, those the IK may move for any driven arm (a whole-body "
                                               "torso); the others hold their home")
    home: dict[str, float] = setting(default_factory=dict, description="joint -> home position; others use the 'home' keyframe or 0")
    velocity_limits: dict[str, float] = setting(description="joint -> max speed (rad/s or m/s)")
    controller: list[ControllerGroup]
    collision: CollisionSpec
    alignment: AlignmentSpec = setting(default_factory=AlignmentSpec)
    homes: dict[str, NamedHome] = setting(default_factory=dict, description="named alternative homes (e.g. 'paper')")
    table_height_m: float = setting(0.0, description="height of the work surface in the robot frame")
    sources: str = ""

    def check(self) -> None:
        bad = [k for k, x in self.velocity_limits.items() if not x > 0]
        if bad:
            raise ValueError(f"velocity limits must be > 0: {bad}")
        actuated = self.actuated_joints()
        controlled = [j for g in self.controller for j in g.joints]
        dup = {j for j in controlled if controlled.count(j) > 1}
        if dup:
            raise ValueError(f"joints in more than one controller group: {sorted(dup)}")
        missing_ctrl = [j for j in actuated if j not in controlled]
        missing_vel = [j for j in actuated if j not in self.velocity_limits]
        if missing_ctrl:
            raise ValueError(f"no controller group for joints {missing_ctrl}")
        if missing_vel:
            raise ValueError(f"no velocity limit for joints {missing_vel}")
        stray = [j for j in self.ik_joints if j not in self.extra_joints]
        if stray:
            raise ValueError(f"ik_joints must be extra_joints: {stray}")
        unknown = [g for pair in self.collision.pairs for g in pair if g not in self.collision.groups]
        if unknown:
            raise ValueError(f"collision pairs name unknown groups {sorted(set(unknown))}")

    def actuated_joints(self) -> list[str]:
        out = list(self.extra_joints)
        for arm in self.arms.values():
            out += arm.joints + (arm.gripper.joints if arm.gripper else [])
        return out


class EmbodimentError(ValueError):
    """A robot folder, model or spec that cannot be loaded, with the reason."""


@dataclass(frozen=True)
class ArmModel:
    """Indices of one arm in the compiled model."""

    name: str
    joint_names: tuple[str, ...]
    qpos_adr: np.ndarray  # (n,) int
    dof_adr: np.ndarray  # (n,) int
    ee_site_id: int
    flange_site_id: int | None
    gripper_qpos_adr: np.ndarray  # (k,) int, empty without a gripper
    gripper: GripperSpec | None


class Embodiment:
    """A loaded robot: the compiled MuJoCo model (with position actuators), arms, limits, pairs."""

    def __init__(self, spec: EmbodimentSpec, root: Path, model: Any):
        import mujoco

        self.spec, self.root, self.model = spec, Path(root), model
        m = model
        self.arms: dict[str, ArmModel] = {}
        for arm_name, arm in spec.arms.items():
            jids = [self._joint_id(j) for j in arm.joints]
            gids = [self._joint_id(j) for j in (arm.gripper.joints if arm.gripper else [])]
            site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, arm.ee_site)
            if site < 0:
                raise EmbodimentError(f"{spec.name}: arm {arm_name}: no site '{arm.ee_site}' in the model")
            flange = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, arm.flange_site) if arm.flange_site else -1
            self.arms[arm_name] = ArmModel(
                name=arm_name, joint_names=tuple(arm.joints),
                qpos_adr=np.array([m.jnt_qposadr[j] for j in jids]), dof_adr=np.array([m.jnt_dofadr[j] for j in jids]),
                ee_site_id=site, flange_site_id=flange if flange >= 0 else None,
                gripper_qpos_adr=np.array([m.jnt_qposadr[j] for j in gids], dtype=int), gripper=arm.gripper,
            )
        self.ik_dof_adr = np.array([m.jnt_dofadr[self._joint_id(j)] for j in spec.ik_joints], dtype=int)
        self.home_qpos = self._home()
        self.velocity_limit = np.full(m.nv, np.inf)
        for j, v in spec.velocity_limits.items():
            self.velocity_limit[m.jnt_dofadr[self._joint_id(j)]] = v
        self.collision_pairs = self._collision_pairs()

    # -- construction -------------------------------------------------------------------------
    def _joint_id(self, name: str) -> int:
        import mujoco

        j = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise EmbodimentError(f"{self.spec.name}: no joint '{name}' in the model")
        return j

    def _home(self) -> np.ndarray:
        import mujoco

        m = self.model
        k = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
        q = m.key_qpos[k].copy() if k >= 0 else m.qpos0.copy()
        for j, v in self.spec.home.items():
            q[m.jnt_qposadr[self._joint_id(j)]] = v
        return q

    def _collision_pairs(self) -> list[tuple[int, int]]:
        import mujoco

        m = self.model
        body_of_group: dict[str, set[int]] = {}
        for g, bodies in self.spec.collision.groups.items():
            ids = set()
            for b in bodies:
                bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b)
                if bid < 0:
                    raise EmbodimentError(f"{self.spec.name}: collision group '{g}' names unknown body '{b}'")
                ids.add(bid)
            body_of_group[g] = ids
        geoms_of_body: dict[int, list[int]] = {}
        for gid in range(m.ngeom):
            if m.geom_group[gid] == COLLISION_GEOM_GROUP:
                geoms_of_body.setdefault(int(m.geom_bodyid[gid]), []).append(gid)
        excluded = set()
        for a, b in self.spec.collision.exclude_bodies:
            ia = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, a)
            ib = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b)
            if ia < 0 or ib < 0:
                raise EmbodimentError(f"{self.spec.name}: excluded pair names unknown body ({a}, {b})")
            excluded.add(frozenset((ia, ib)))
        pairs: set[tuple[int, int]] = set()
        for ga, gb in self.spec.collision.pairs:
            if ga == gb:
                body_pairs = combinations(sorted(body_of_group[ga]), 2)
            else:
                body_pairs = ((a, b) for a in body_of_group[ga] for b in body_of_group[gb] if a != b)
            for ba, bb in body_pairs:
                if self.adjacent(ba, bb) or frozenset((ba, bb)) in excluded:
                    continue
                if self.joint_gap(ba, bb) < self.spec.collision.min_joint_gap:
                    continue
                for x in geoms_of_body.get(ba, []):
                    for y in geoms_of_body.get(bb, []):
                        pairs.add((min(x, y), max(x, y)))
        return sorted(pairs)

    def adjacent(self, a: int, b: int) -> bool:
        """Bodies joined directly by one joint: welded (joint-free) bodies count as their parent."""
        m = self.model

        def rigid(x: int) -> int:
            while x > 0 and m.body_jntnum[x] == 0:
                x = int(m.body_parentid[x])
            return x

        ra, rb = rigid(a), rigid(b)
        return ra == rb or rigid(int(m.body_parentid[ra])) == rb or rigid(int(m.body_parentid[rb])) == ra

    def joint_gap(self, a: int, b: int) -> int:
        """Number of joints on the kinematic-tree path between two bodies."""
        m = self.model

        def ancestors(x: int) -> list[int]:
            out = [x]
            while x > 0:
                x = int(m.body_parentid[x])
                out.append(x)
            return out

        pa, pb = ancestors(a), ancestors(b)
        common = next(x for x in pa if x in set(pb))
        path = pa[: pa.index(common)] + pb[: pb.index(common)]
        return int(sum(m.body_jntnum[x] for x in path))

    # -- queries --------------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def dof(self) -> int:
        return int(self.model.nu)

    def make_data(self, qpos: np.ndarray | None = None):
        """A fresh MjData at ``qpos`` (home by default), forward kinematics done."""
        import mujoco

        d = mujoco.MjData(self.model)
        d.qpos[:] = self.home_qpos if qpos is None else qpos
        d.ctrl[:] = self.ctrl_for(d.qpos)
        mujoco.mj_forward(self.model, d)
        return d

    def ctrl_for(self, qpos: np.ndarray) -> np.ndarray:
        """Actuator targets that hold ``qpos`` (actuator i drives joint ``actuator_trnid[i]``)."""
        m = self.model
        return np.array([qpos[m.jnt_qposadr[m.actuator_trnid[i, 0]]] for i in range(m.nu)])

    def site_pose(self, data, site_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(position m, quaternion wxyz) of a site in the robot frame."""
        import mujoco

        q = np.empty(4)
        mujoco.mju_mat2Quat(q, data.site_xmat[site_id])
        return data.site_xpos[site_id].copy(), q

    def home_tcp(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        d = self.make_data()
        return self.site_pose(d, self.arms[arm].ee_site_id)

    @property
    def home_names(self) -> list[str]:
        """``default`` (the model's home) and the spec's named alternatives."""
        return ["default", *self.spec.homes]

    def with_home(self, name: str) -> "Embodiment":
        """This robot with home ``name`` (``default`` or one of ``spec.homes``): same model, its home
        joints replaced -- what alignment, IK posture and the simulation start from."""
        import copy

        if name == "default":
            return self
        if name not in self.spec.homes:
            raise EmbodimentError(f"{self.name}: no home '{name}' (known: {', '.join(self.home_names)})")
        out = copy.copy(self)
        q = self.home_qpos.copy()
        for j, v in self.spec.homes[name].home.items():
            q[self.model.jnt_qposadr[self._joint_id(j)]] = v
        out.home_qpos = q
        out.home_name = name
        return out

    home_name = "default"

    def gripper_qpos(self, arm: str, width_m: float) -> np.ndarray:
        """Finger joint positions for an opening ``width_m`` (clipped to the gripper's range)."""
        g = self.arms[arm].gripper
        if g is None:
            return np.zeros(0)
        w = float(np.clip(width_m, 0.0, g.max_width_m))
        return np.full(len(g.joints), g.scale * w + g.offset)

    def min_pair_distance(self, data, cutoff: float = 0.2) -> tuple[float, tuple[int, int] | None]:
        """Smallest signed distance (m) over the self-collision pairs (negative = penetration)."""
        import mujoco

        best, where = cutoff, None
        fromto = np.zeros(6)
        for a, b in self.collision_pairs:
            dist = mujoco.mj_geomDistance(self.model, data, a, b, cutoff, fromto)
            if dist < best:
                best, where = dist, (a, b)
        return best, where

    def pair_names(self, pair: tuple[int, int]) -> tuple[str, str]:
        import mujoco

        m = self.model
        return tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) for g in pair)  # type: ignore[return-value]

    def joint_table(self) -> list[dict[str, Any]]:
        """Every actuated joint with its range, velocity limit and force limit."""
        import mujoco

        m = self.model
        rows = []
        for i in range(m.nu):
            j = int(m.actuator_trnid[i, 0])
            rows.append({
                "name": mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j),
                "type": "slide" if int(m.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_SLIDE) else "hinge",
                "range": [float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1])],
                "velocity_limit": float(self.velocity_limit[m.jnt_dofadr[j]]),
                "force_limit": float(m.actuator_forcerange[i, 1]),
                "kp": float(m.actuator_gainprm[i, 0]),
            })
        return rows

    def describe(self) -> dict[str, Any]:
        d = self.make_data()
        arms = []
        for name, arm in self.arms.items():
            pos, quat = self.site_pose(d, arm.ee_site_id)
            arms.append({"name": name, "joints": list(arm.joint_names), "ee_site": self.spec.arms[name].ee_site,
                         "home_tcp_pos": [round(float(x), 6) for x in pos], "home_tcp_quat": [round(float(x), 6) for x in quat],
                         "gripper_joints": list(arm.gripper.joints) if arm.gripper else []})
        dist, pair = self.min_pair_distance(d, cutoff=1.0)
        return {"name": self.name, "description": self.spec.description, "root": str(self.root), "dof": self.dof,
                "arms": arms, "extra_joints": list(self.spec.extra_joints), "joints": self.joint_table(),
                "n_collision_pairs": len(self.collision_pairs),
                "home_min_pair_distance_m": round(float(dist), 6),
                "home_closest_pair": list(self.pair_names(pair)) if pair else None,
                "table_height_m": self.spec.table_height_m}


#: geoms in this MuJoCo geom group are collision geometry (visual-only geoms use other groups)
COLLISION_GEOM_GROUP = 3


def robot_search_path(extra: Sequence[str | Path] = ()) -> list[Path]:
    """Folders holding robot folders: ``$VISTA_ROBOTS_PATH`` (os.pathsep-separated), then ``extra``
    (the caller's own robots, e.g. the project's ``robots/`` as ``robots.ROBOTS_DIR``). Nothing is
    looked up by importing a package: the caller says where robots live."""
    import os

    return [Path(p) for p in os.environ.get("VISTA_ROBOTS_PATH", "").split(os.pathsep) if p] + [Path(p) for p in extra]


def available_robots(extra: Sequence[str | Path] = ()) -> list[str]:
    names: set[str] = set()
    for d in robot_search_path(extra):
        names.update(p.parent.name for p in d.glob(f"*/{SPEC_FILE}"))
    return sorted(names)


def resolve_robot(name_or_path: str | Path, extra: Sequence[str | Path] = ()) -> Path:
    """A robot folder: the given folder, or the first ``<dir>/<name>`` on the search path."""
    p = Path(name_or_path)
    if p.is_dir():
        return p
    for d in robot_search_path(extra):
        if (d / str(name_or_path) / SPEC_FILE).is_file():
            return d / str(name_or_path)
    raise EmbodimentError(f"unknown robot '{name_or_path}': not a folder and not one of {', '.join(available_robots(extra))}")


def load_robot(name_or_path: str | Path, extra: Sequence[str | Path] = ()) -> Embodiment:
    """Load a robot by name (search path) or folder."""
    return load_embodiment(resolve_robot(name_or_path, extra))


def load_spec(folder: Path) -> EmbodimentSpec:
    path = Path(folder) / SPEC_FILE
    if not path.is_file():
        raise EmbodimentError(f"no {SPEC_FILE} in {folder}")
    try:
        raw = yaml.load(path.read_text(), Loader=_SAFE_LOADER)
        return EmbodimentSpec.model_validate(raw)
    except Exception as exc:
        raise EmbodimentError(f"{path}: {exc}") from exc


def load_embodiment(folder: str | Path) -> Embodiment:
    """Load ``folder/embodiment.yaml`` and its model; add the position actuators it specifies.
    (Parsing and compiling take a few milliseconds -- 3 to 6 ms for the reference robots -- so
    compiled models are not cached.)"""
    folder = Path(folder).resolve()
    spec = load_spec(folder)
    model_path = folder / spec.model
    if not model_path.is_file():
        raise EmbodimentError(f"{spec.name}: model file {model_path} not found")
    return Embodiment(spec, folder, _compile(spec, folder, model_path))


def _compile(spec: "EmbodimentSpec", folder: Path, model_path: Path):
    import mujoco

    try:
        mspec = mujoco.MjSpec.from_file(str(model_path))
    except Exception as exc:
        raise EmbodimentError(f"{spec.name}: cannot parse {model_path.name}: {exc}") from exc
    for arm_name, arm in spec.arms.items():
        if arm.ee_body is not None and mspec.site(arm.ee_site) is None:
            body = mspec.body(arm.ee_body)
            if body is None:
                raise EmbodimentError(f"{spec.name}: arm {arm_name}: no body '{arm.ee_body}' for the ee site")
            body.add_site(name=arm.ee_site, pos=list(arm.ee_offset_m))
    existing = {a.name for a in mspec.actuators}
    for group in spec.controller:
        for j in group.joints:
            name = f"act_{j}"
            if name in existing:
                continue
            act = mspec.add_actuator()
            act.name, act.target, act.trntype = name, j, mujoco.mjtTrn.mjTRN_JOINT
            act.set_to_position(kp=group.kp, kv=group.kv)
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-group.force_limit, group.force_limit]
    # joint-space order of actuators: arms, then extra joints, as the spec lists them
    try:
        model = mspec.compile()
    except Exception as exc:
        raise EmbodimentError(f"{spec.name}: MuJoCo cannot compile {model_path.name}: {exc}") from exc
    return model
