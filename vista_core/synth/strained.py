"""A corpus with a known spread of executability: pick-and-place demonstrations, a chosen share
strained for one robot by a measured amount.

Every episode is one right-hand demonstration of "pick up the blue block and place it on the
purple towel": from the start pose down to the block (grasp), over to the towel (release), up.
Poses are designed in the target robot's base frame at its home TCP (so the replay's alignment,
SPEC §5, maps them back exactly) and written in the synthetic world frame of
:mod:`vista_core.synth.motion` (table at z = 0, the start 0.25 m above it, the camera looking
down), with the fisheye wrist video rendered on the same poses.

What is done to an episode, and how much, is measured on the robot's own kinematics with the
replay's IK (quasi-static, collision avoidance off, so it shows what the pose asks for):

* ``none``: every keyframe at least ``inside_m`` inside the arm's reach along its ray from the
  start, the solved joint path never closer than ``clear_m`` (45 mm: s_sr's 100) between links,
  peak joint speed ``0.25-0.5`` of the joints' limits;
* ``reach``: the place point moved along its ray from the start to ``margin_m`` (m) beyond the
  farthest point the arm reaches on that ray with the demonstrated orientation (within 2 mm and
  1 deg; found by bisection);
* ``speed``: the motion time-scaled so its solved joint path peaks at ``speed_factor`` (1.5-3)
  times a joint's velocity limit (grasp and release keep their dwell; less where the hand would
  pass 1.5 m/s, which no tracker takes for a hand);
* ``posture``: the place point moved from its normal spot towards the arm's shoulder until the
  solved posture leaves ``clearance_m`` (m, <= 15 mm; negative: links overlap) between two links.

The truth is ``episode.metadata["strain"]`` (a :class:`Strain` as a dict), stored in the scene
sidecar next to the container and in ``ground_truth.json`` of the corpus folder.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from vista_core.embodiment import Embodiment
from vista_core.episode import NS_PER_S, ArmTrack, CameraStream, Episode, uniform_timestamps_ns
from vista_core.replay.alignment import DemoFrame
from vista_core.rotations import normalize, quat_multiply, wxyz_to_xyzw, xyzw_to_wxyz
from vista_core.synth.motion import DOWN_XYZW, GRIPPER_CLOSED_M, GRIPPER_OPEN_M, Keyframe, sample_keyframes
from vista_core.synth.scene import PALETTE, FisheyeCamera, RenderedFrames, Scene, SceneObject

KINDS = ("none", "reach", "speed", "posture")
TASK = "pick up the blue block and place it on the purple towel"
#: the start of the right hand in the synthetic world frame (m; the table at z = 0)
WORLD_START = np.array([0.45, -0.2, 0.25])


@dataclass(frozen=True)
class Strain:
    """What was done to one demonstration (lengths m, speeds as a share of the joints' limits)."""

    kind: str
    robot: str
    arm: str
    peak_joint_speed: float  # the solved joint path's peak |qdot| / limit over joints (1 = at a limit)
    reach_m: float  # the arm's reach along the place point's ray from the start
    place_m: float  # the place point's distance from the start (reach: reach_m + margin_m, on the ray)
    min_clearance_m: float  # the solved posture's smallest link-pair distance along the path
    margin_m: float | None = None  # reach: how far beyond the reach the place point is
    speed_factor: float | None = None  # speed: the peak joint speed / limit it was scaled to
    clearance_m: float | None = None  # posture: the clearance the place point was chosen for
    pair: tuple[str, str] | None = None  # the closest link pair of the solved path

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class ArmKinematics:
    """Quasi-static IK of one arm (the replay's solver without its velocity budget or collision
    rows): where a pose can be held, the joint path of a TCP path, and the link clearance."""

    def __init__(self, emb: Embodiment, arm: str):
        import mujoco

        from vista_core.replay.ik import IKParams, TickIK

        self.emb, self.arm, self.a = emb, arm, emb.arms[arm]
        self.ik = TickIK(emb, [arm], 0.05, IKParams(collision_avoidance=False), velocity_limited=False)
        self.data = emb.make_data(emb.home_qpos)
        mujoco.mj_kinematics(emb.model, self.data)
        self.shoulder = self.data.xpos[emb.model.jnt_bodyid[emb.model.dof_jntid[self.a.dof_adr[0]]]].copy()
        self.home_p, self.home_q = emb.home_tcp(arm)  # m, wxyz

    def hold(self, p: np.ndarray, q_wxyz: np.ndarray, q0: np.ndarray, iters: int = 40) -> tuple[float, float, np.ndarray]:
        """(position error m, rotation error deg, joints) holding the pose from ``q0``."""
        import mujoco

        from vista_core.replay.engine import _rot_err_deg

        q = np.asarray(q0, float).copy()
        for _ in range(iters):
            q = self.ik.solve({self.arm: (p, q_wxyz)}, q).q.copy()
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.emb.model, self.data)
        site = self.a.ee_site_id
        return float(np.linalg.norm(self.data.site_xpos[site] - p)), _rot_err_deg(q_wxyz, self.data.site_xmat[site]), q

    def clearance(self, q: np.ndarray) -> tuple[float, tuple[str, str] | None]:
        import mujoco

        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.emb.model, self.data)
        d, pair = self.emb.min_pair_distance(self.data)
        return d, (self.emb.pair_names(pair) if pair else None)

    def reach_along(self, start: np.ndarray, direction: np.ndarray, q_wxyz: np.ndarray, s_in: float,
                    s_out: float = 1.5, tol_m: float = 0.002) -> float:
        """The farthest distance s from ``start`` along the unit ``direction`` (with s_in reachable)
        where the pose is held within 2 mm and 1 deg, to ``tol_m``."""
        lo, hi = s_in, s_out
        _, _, q_lo = self.hold(start + lo * direction, q_wxyz, self.emb.home_qpos)
        while hi - lo > tol_m:
            mid = 0.5 * (lo + hi)
            e, r, q = self.hold(start + mid * direction, q_wxyz, q_lo)
            if e < 0.002 and r < 1.0:
                lo, q_lo = mid, q
            else:
                hi = mid
        return lo

    def joint_path(self, pos: np.ndarray, quat_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(joint path (N, nq), whether each sample is held within 2 mm and 1 deg) following the TCP
        path sample by sample."""
        q = self.emb.home_qpos.copy()
        out, held = [], []
        for p, qw in zip(pos, quat_wxyz):
            e, r, q = self.hold(p, qw, q, iters=6)
            out.append(q)
            held.append(e < 0.002 and r < 1.0)
        return np.array(out), np.array(held)

    def peak_speed(self, qpath: np.ndarray, held: np.ndarray, dt_s: float) -> float:
        """The largest |qdot| / limit over the arm's joints, between consecutive held samples."""
        v = np.abs(np.diff(qpath[:, self.a.qpos_adr], axis=0)) / dt_s / self.emb.velocity_limit[self.a.dof_adr]
        ok = held[1:] & held[:-1]
        return float(np.max(v[ok])) if ok.any() else 0.0

    def path_clearance(self, qpath: np.ndarray) -> tuple[float, tuple[str, str] | None]:
        best: tuple[float, tuple[str, str] | None] = (np.inf, None)
        for q in qpath[::2]:
            c = self.clearance(q)
            if c[0] < best[0]:
                best = c
        return best


def _yawed(q_home_wxyz: np.ndarray, yaw_deg: float) -> np.ndarray:
    """The home TCP orientation turned by ``yaw_deg`` about the robot's vertical, xyzw."""
    h = np.radians(yaw_deg) / 2
    return normalize(quat_multiply(np.array([0.0, 0.0, np.sin(h), np.cos(h)]), wxyz_to_xyzw(q_home_wxyz)))


def _keys(start, q0, pick, q1, place, q2, speeds: np.ndarray) -> list[Keyframe]:
    """start -> pick (grasp) -> place (release) -> 8 cm up, minimum-jerk segments at peak ``speeds`` m/s."""
    up = place + np.array([0.0, 0.0, 0.08])
    pts, quats = [start, pick, place, up], [q0, q1, q2, q2]
    grips, dwells = [GRIPPER_OPEN_M, GRIPPER_CLOSED_M, GRIPPER_OPEN_M, GRIPPER_OPEN_M], [0.3, 0.5, 0.5, 0.3]
    keys = [Keyframe(0.0, dwells[0], pts[0], quats[0], grips[0])]
    t = dwells[0]
    for i in range(1, 4):
        t += max(float(np.linalg.norm(pts[i] - pts[i - 1])) * 1.875 / speeds[i - 1], 0.6)
        keys.append(Keyframe(t, dwells[i], pts[i], quats[i], grips[i]))
        t += dwells[i]
    return keys


def _retimed(keys: list[Keyframe], stretch: float) -> list[Keyframe]:
    """Every motion segment ``stretch`` times longer; the dwells (grasp, release) keep their length."""
    out = [keys[0]]
    for a, b in zip(keys[:-1], keys[1:]):
        prev = out[-1]
        out.append(Keyframe(prev.t + prev.dwell + stretch * (b.t - a.t - a.dwell), b.dwell, b.position, b.quat_xyzw, b.gripper))
    return out


def _peak_speed_m_s(pos: np.ndarray, fps: float) -> float:
    return float(np.max(np.linalg.norm(np.diff(pos, axis=0), axis=1)) * fps) if len(pos) > 1 else 0.0


def _sample(keys: list[Keyframe], fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    end = keys[-1].t + keys[-1].dwell
    n = int(np.floor(end * fps)) + 1
    t_ns = uniform_timestamps_ns(n, fps)
    pos, quat, grip = sample_keyframes(keys, t_ns / NS_PER_S)
    return t_ns, pos, quat, grip


class StrainedCorpus:
    """Generates the demonstrations for ``emb`` (see the module doc); ``episode(seed, kind)``."""

    def __init__(self, emb: Embodiment, *, fps: float = 30.0, image_size: int = 64, inside_m: float = 0.05,
                 margin_m: tuple[float, float] = (0.06, 0.18), speed_factor: tuple[float, float] = (1.5, 3.0),
                 clearance_m: tuple[float, float] = (-0.005, 0.015), clear_m: float = 0.045,
                 normal_speed: tuple[float, float] = (0.25, 0.5), max_hand_m_s: float = 1.5, yaw_deg: float = 15.0):
        self.emb, self.fps, self.image_size, self.inside_m, self.clear_m = emb, fps, image_size, inside_m, clear_m
        self.normal_speed, self.max_hand_m_s, self.yaw_deg = normal_speed, max_hand_m_s, yaw_deg
        self.margin_m, self.speed_factor, self.clearance_m = margin_m, speed_factor, clearance_m
        self.arm = emb.spec.alignment.single_arm
        self.kin = ArmKinematics(emb, self.arm)
        self.frame = DemoFrame(emb, self.arm, WORLD_START, DOWN_XYZW)

    def to_world(self, pos: np.ndarray, quat_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Robot-frame poses in the recording's world frame (the inverse of the replay's alignment
        for a demonstration starting at :data:`WORLD_START`, pointing down)."""
        return self.frame.to_demo(pos, quat_xyzw)

    def _layout(self, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
        """A normal pick and place (robot frame), every keyframe ``inside_m`` within reach."""
        k = self.kin
        for _ in range(50):
            pick = k.home_p + np.array([rng.uniform(-0.05, 0.12), rng.uniform(-0.12, 0.08), -0.15])
            place = k.home_p + np.array([rng.uniform(-0.05, 0.12), rng.uniform(-0.12, 0.08), -0.10])
            if np.linalg.norm(place[:2] - pick[:2]) < 0.08:
                continue
            q1, q2 = _yawed(k.home_q, rng.uniform(-self.yaw_deg, self.yaw_deg)), _yawed(k.home_q, rng.uniform(-self.yaw_deg, self.yaw_deg))
            ok = True
            for p, qq in ((pick, q1), (place, q2)):
                d = p - k.home_p
                s = float(np.linalg.norm(d))
                if k.reach_along(k.home_p, d / s, xyzw_to_wxyz(qq), s, s + self.inside_m + 0.004) < s + self.inside_m:
                    ok = False
                    break
            if ok:
                return pick, q1, place, q2
        raise RuntimeError(f"no reachable pick and place for {self.emb.name} in 50 draws")

    def episode(self, seed: int, kind: str, episode_id: str | None = None) -> Episode:
        if kind not in KINDS:
            raise ValueError(f"unknown strain {kind!r} (known: {', '.join(KINDS)})")
        rng = np.random.default_rng(seed)
        k = self.kin
        q0 = wxyz_to_xyzw(k.home_q)
        for _ in range(30):  # a normal demonstration first: held all along and clear of the links
            pick, q1, place, q2 = self._layout(rng)
            speeds = rng.uniform(0.15, 0.3, 3)
            _, pos, quat, _ = _sample(_keys(k.home_p, q0, pick, q1, place, q2, speeds), self.fps)
            qpath, held = k.joint_path(pos, xyzw_to_wxyz(quat))
            if held.all() and k.path_clearance(qpath)[0] >= self.clear_m:
                break
        else:
            raise RuntimeError(f"no clear pick and place for {self.emb.name} in 30 draws (seed {seed})")
        # the pace: the normal path's motion retimed so its joints peak at the wanted share of their
        # limits; a speed strain then plays it speed_factor times a limit (a hand moves <= max_hand_m_s)
        keys = _keys(k.home_p, q0, pick, q1, place, q2, speeds)
        stretch, u = self._pace(keys, 1.0, k.peak_speed(qpath, held, 1.0 / self.fps), float(rng.uniform(*self.normal_speed)))
        if kind == "speed":
            hand = _peak_speed_m_s(_sample(_retimed(keys, stretch), self.fps)[1], self.fps)
            want = min(float(rng.uniform(*self.speed_factor)), u * self.max_hand_m_s / hand)
            stretch, u = self._pace(keys, stretch, u, want)
        ray = (place - k.home_p) / np.linalg.norm(place - k.home_p)
        s_place = float(np.linalg.norm(place - k.home_p))
        reach = k.reach_along(k.home_p, ray, xyzw_to_wxyz(q2), s_place)
        extra: dict[str, Any] = {}
        if kind == "reach":
            extra["margin_m"] = margin = float(rng.uniform(*self.margin_m))
            place = k.home_p + (reach + margin) * ray
            s_place = reach + margin
        elif kind == "posture":
            extra["clearance_m"] = target = float(rng.uniform(*self.clearance_m))
            place = self._towards_shoulder(place, q2, target)
            s_place = float(np.linalg.norm(place - k.home_p))
        keys = _retimed(_keys(k.home_p, q0, pick, q1, place, q2, speeds), stretch)
        t_ns, pos, quat, grip = _sample(keys, self.fps)
        qpath, held = k.joint_path(pos, xyzw_to_wxyz(quat))
        u = k.peak_speed(qpath, held, 1.0 / self.fps)
        if kind == "speed":
            extra["speed_factor"] = round(u, 4)
        clear, pair = k.path_clearance(qpath)
        strain = Strain(kind, self.emb.name, self.arm, round(u, 4), round(reach, 4), round(s_place, 4), round(clear, 4),
                        pair=pair, **extra)
        p_w, q_w = self.to_world(pos, quat)
        pick_w, _ = self.to_world(pick[None], q1[None])
        place_w, _ = self.to_world(place[None], q2[None])
        scene = Scene(objects=(
            SceneObject("purple towel", (float(place_w[0, 0]), float(place_w[0, 1])), (0.06, 0.05), float(rng.uniform(-np.pi, np.pi)),
                        PALETTE["purple towel"]),
            SceneObject("blue block", (float(pick_w[0, 0]), float(pick_w[0, 1])), (0.025, 0.025), float(rng.uniform(-np.pi, np.pi)),
                        PALETTE["blue block"])))
        camera = FisheyeCamera(width=self.image_size, height=self.image_size)
        arm = ArmTrack(t_ns=t_ns, position=p_w, quat_xyzw=q_w, gripper_width=grip)
        cams = {"right_wrist": CameraStream(frames=RenderedFrames(scene, camera, p_w, q_w), t_ns=t_ns,
                                            intrinsics={"model": "equidistant", "fov_deg": camera.fov_deg,
                                                        "width": camera.width, "height": camera.height})}
        return Episode(episode_id or f"strained-{seed}", "synthetic", "synthetic", {"right": arm}, cams, TASK,
                       metadata={"seed": seed, "fps": self.fps, "strain": strain.to_json()})

    def _pace(self, keys: list[Keyframe], stretch: float, u: float, want: float) -> tuple[float, float]:
        """(stretch, peak joint speed / limit): the motion retimed until its joints peak at ``want``
        (sampling moves the peak a little: re-measured and corrected, to 2 %)."""
        for _ in range(4):
            stretch *= u / want
            _, pos, quat, _ = _sample(_retimed(keys, stretch), self.fps)
            qpath, held = self.kin.joint_path(pos, xyzw_to_wxyz(quat))
            u = self.kin.peak_speed(qpath, held, 1.0 / self.fps)
            if abs(u / want - 1) < 0.02:
                break
        return stretch, u

    def _towards_shoulder(self, place: np.ndarray, q2: np.ndarray, target_m: float) -> np.ndarray:
        """The point on the segment place -> shoulder whose held posture has clearance ``target_m``."""
        k = self.kin
        qw = xyzw_to_wxyz(q2)
        lo, hi = 0.0, 1.0  # share of the way to the shoulder: lo clear, hi not (or unreachable)
        _, _, q_lo = k.hold(place, qw, self.emb.home_qpos)
        while hi - lo > 0.005:
            mid = 0.5 * (lo + hi)
            p = place + mid * (k.shoulder - place)
            e, r, q = k.hold(p, qw, q_lo)
            if e < 0.002 and r < 1.0 and k.clearance(q)[0] > target_m:
                lo, q_lo = mid, q
            else:
                hi = mid
        return place + hi * (k.shoulder - place)


def strained_kinds(n: int, share: float, rng: np.random.Generator) -> list[str]:
    """``n`` kinds: ``round(share n)`` strained (reach, speed, posture in turn), the rest none, shuffled."""
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"the strained share must be in [0, 1], got {share}")
    m = int(round(share * n))
    kinds = [KINDS[1 + i % 3] for i in range(m)] + ["none"] * (n - m)
    rng.shuffle(kinds)
    return kinds


def corpus_name(robot: str) -> str:
    return f"strained-{robot}.zarr.zip"


def write_corpus(emb: Embodiment, out: str | Path, n: int, *, share: float = 0.5, seed: int = 0, fps: float = 30.0,
                 image_size: int = 64, on_episode: Callable[[int], None] | None = None) -> dict[str, Any]:
    """``n`` demonstrations for ``emb`` (``share`` strained) in one UMI zarr under ``out``; returns
    the ground truth as written to ``out/ground_truth.json``: ``{"container", "robot", "episodes":
    {episode_id: strain}}`` with the ids the readers give (``<container>#NNNN``)."""
    from vista_core import atomic
    from vista_core.synth.generate import write_episodes

    out = Path(out)
    gen = StrainedCorpus(emb, fps=fps, image_size=image_size)
    kinds = strained_kinds(n, share, np.random.default_rng([seed, 0x57]))
    eps = []
    for i, kind in enumerate(kinds):
        eps.append(gen.episode(seed * 100_003 + i, kind, episode_id=f"strained-{emb.name}-{i:04d}"))
        if on_episode:
            on_episode(i)
    path = write_episodes(eps, "umi_zarr", out, corpus_name(emb.name).removesuffix(".zarr.zip"), fps=fps)
    truth = {"container": path.name, "robot": emb.name, "share": share, "seed": seed, "fps": fps, "task": TASK,
             "episodes": {f"{path.name}#{i:04d}": ep.metadata["strain"] for i, ep in enumerate(eps)}}
    atomic.write_text(out / "ground_truth.json", json.dumps(truth, indent=1))
    return truth
