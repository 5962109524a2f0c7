"""Offscreen pictures of an embodiment (MuJoCo renderer; OSMesa on CPU, EGL on a GPU).

The camera frames the whole robot from the front at three-quarters: it looks at the centre of
the robot's geometry (floor excluded) against the direction the arms reach (base -> mean TCP),
turned 35 degrees to the robot's left, 20 degrees from above, far enough that the geometry's
bounding sphere fits the field of view. The kinematic chain is drawn too, as thin links from each
body's origin to its parent's (models made of fitted collision boxes, like r1pro's, otherwise
show gaps between links).

Set ``MUJOCO_GL`` before MuJoCo is first imported (the CLI defaults it to ``osmesa``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

AZIMUTH_OFFSET_DEG = 35.0  # three-quarters: turned from straight-on
ELEVATION_DEG = -20.0  # looking down
LINK_RADIUS_M = 0.012
LINK_RGBA = (0.45, 0.45, 0.5, 1.0)


def pose_qpos(emb, pose: str = "home", *, seed: int = 0) -> np.ndarray:
    """Joint positions for ``pose``: ``home``, another home name (``robots show`` lists them),
    ``random`` (every arm joint uniform in its range, seeded) or comma-separated radians for every
    arm joint in ``robots show`` order (left arm, then right)."""
    m = emb.model
    if pose == "random":
        q = emb.home_qpos.copy()
        rng = np.random.default_rng(seed)
        for arm in emb.arms.values():
            for qa, da in zip(arm.qpos_adr, arm.dof_adr):
                lo, hi = m.jnt_range[m.dof_jntid[da]]
                q[qa] = rng.uniform(lo, hi)
        return q
    if pose == "home" or pose in emb.home_names:
        return emb.with_home("default" if pose == "home" else pose).home_qpos.copy()
    try:
        values = [float(v) for v in pose.split(",")]
    except ValueError:
        raise ValueError(f"unknown pose '{pose}': use home, random, a home name ({', '.join(emb.home_names)}) "
                         "or comma-separated joint angles (rad)") from None
    adrs = [qa for arm in emb.arms.values() for qa in arm.qpos_adr]
    if len(values) != len(adrs):
        raise ValueError(f"{emb.name} has {len(adrs)} arm joints; the pose gives {len(values)} values")
    if not np.isfinite(values).all():
        raise ValueError(f"the pose's joint angles must be finite numbers, got {pose}")
    q = emb.home_qpos.copy()
    q[adrs] = values
    return q


def _robot_geoms(m) -> list[int]:
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]


def frame_camera(emb, d, aspect: float = 4 / 3):
    """The three-quarter front camera framing the robot in ``d`` (kinematics computed); the front
    is where its arms reach at home."""
    import mujoco

    m = emb.model
    geoms = _robot_geoms(m)
    centres = d.geom_xpos[geoms]
    radii = m.geom_rbound[geoms]
    lo, hi = (centres - radii[:, None]).min(0), (centres + radii[:, None]).max(0)
    centre = (lo + hi) / 2
    home = emb.make_data()  # the robot's front: where its arms reach at home, whatever the pose shown
    mujoco.mj_kinematics(m, home)
    root = home.xpos[1] if m.nbody > 1 else np.zeros(3)
    reach = np.mean([home.site_xpos[a.ee_site_id] for a in emb.arms.values()], axis=0) - root
    forward = np.arctan2(reach[1], reach[0]) if np.hypot(reach[0], reach[1]) > 1e-3 else 0.0
    cam = mujoco.MjvCamera()
    cam.lookat[:] = centre
    # MuJoCo's free camera looks along its azimuth: face the robot (forward + 180) and turn to its left
    cam.azimuth = float(np.degrees(forward) + 180.0 - AZIMUTH_OFFSET_DEG)
    cam.elevation = ELEVATION_DEG
    cam.distance = _fit_distance(centres, radii, centre, cam.azimuth, cam.elevation, np.radians(m.vis.global_.fovy), aspect)
    return cam


def _fit_distance(centres: np.ndarray, radii: np.ndarray, lookat: np.ndarray, azimuth_deg: float, elevation_deg: float,
                  fovy: float, aspect: float, margin: float = 0.92) -> float:
    """The nearest camera distance at which every geom's bounding sphere is inside the frame (with
    ``margin`` of the half-angles), by bisection: the camera sits at ``lookat - distance * f``."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    f = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    ty, tx = margin * np.tan(fovy / 2), margin * np.tan(fovy / 2) * aspect

    def fits(dist: float) -> bool:
        v = centres - (lookat - dist * f)
        z = v @ f
        return bool(np.all(z > radii) and np.all(np.abs(v @ right) + radii <= z * tx)
                    and np.all(np.abs(v @ up) + radii <= z * ty))

    lo, hi = 0.05, 50.0
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    return hi


def _add_links(emb, d, scene, segid: int | None = None) -> None:
    """Capsules from each robot body's origin to its parent's (the kinematic chain)."""
    import mujoco

    m = emb.model
    for b in range(2, m.nbody):
        p = int(m.body_parentid[b])
        a, c = d.xpos[p], d.xpos[b]
        if np.linalg.norm(c - a) < 1e-4 or scene.ngeom >= scene.maxgeom:
            continue
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.zeros(9),
                            np.array(LINK_RGBA, dtype=np.float32))
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, LINK_RADIUS_M, a, c)
        if segid is not None:  # count as the robot in a segmentation render
            g.objtype, g.objid, g.segid = int(mujoco.mjtObj.mjOBJ_GEOM), segid, segid
        scene.ngeom += 1


def _options():
    import mujoco

    opt = mujoco.MjvOption()
    for g in range(len(opt.geomgroup)):
        opt.geomgroup[g] = 1  # collision geometry (group 3) too
    return opt


def render_pose(emb, out: Path, pose: str = "home", *, width: int = 960, height: int = 720, seed: int = 0) -> Path:
    """Render the robot in ``pose`` (see :func:`pose_qpos`) to the PNG ``out``."""
    import cv2

    img = render_array(emb, pose_qpos(emb, pose, seed=seed), width=width, height=height)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), img[..., ::-1]):
        raise OSError(f"cannot write {out}")
    return out


def render_array(emb, qpos: np.ndarray, *, width: int = 960, height: int = 720, segmentation: bool = False) -> np.ndarray:
    """RGB ``(H, W, 3)`` uint8, or with ``segmentation`` a boolean robot mask ``(H, W)``."""
    import mujoco

    m = emb.model
    d = emb.make_data(qpos)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    width, height = min(width, m.vis.global_.offwidth), min(height, m.vis.global_.offheight)
    cam, opt = frame_camera(emb, d, width / height), _options()
    robot_geom = _robot_geoms(m)[0]
    with mujoco.Renderer(m, height=height, width=width) as r:
        r.update_scene(d, camera=cam, scene_option=opt)
        _add_links(emb, d, r.scene, segid=robot_geom if segmentation else None)
        if not segmentation:
            return r.render()
        r.enable_segmentation_rendering()
        seg = r.render()
    objid, objtype = seg[..., 0], seg[..., 1]
    robot = np.zeros(m.ngeom + 1, bool)
    robot[_robot_geoms(m)] = True
    return (objtype == int(mujoco.mjtObj.mjOBJ_GEOM)) & robot[np.clip(objid, 0, m.ngeom)] & (objid >= 0)


def render_home(embodiment, out: Path, *, width: int = 960, height: int = 720) -> Path:
    """Render the robot at home (kept for callers of the earlier API)."""
    return render_pose(embodiment, out, "home", width=width, height=height)
