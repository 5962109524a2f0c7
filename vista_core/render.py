"""Offscreen pictures of an embodiment (MuJoCo renderer; OSMesa on CPU, EGL on a GPU).

Set ``MUJOCO_GL`` before MuJoCo is first imported (the CLI defaults it to ``osmesa``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def render_home(embodiment, out: Path, *, width: int = 960, height: int = 720) -> Path:
    """Render the robot at home from a front-left three-quarter view, collision geoms shown."""
    import cv2
    import mujoco

    m = embodiment.model
    d = embodiment.make_data()
    width, height = min(width, m.vis.global_.offwidth), min(height, m.vis.global_.offheight)
    opt = mujoco.MjvOption()
    for g in range(len(opt.geomgroup)):
        opt.geomgroup[g] = 1  # collision geometry (group 3) and sites (group 4) too
    opt.sitegroup[4] = 1
    cam = mujoco.MjvCamera()
    tcps = np.array([d.site_xpos[a.ee_site_id] for a in embodiment.arms.values()])
    cam.lookat[:] = (tcps.mean(0) + np.array([-0.2, 0.0, 0.2])) * np.array([1, 1, 1])
    cam.distance, cam.azimuth, cam.elevation = 2.2, 155.0, -22.0
    with mujoco.Renderer(m, height=height, width=width) as r:
        r.update_scene(d, camera=cam, scene_option=opt)
        img = r.render()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), img[..., ::-1]):
        raise OSError(f"cannot write {out}")
    return out
