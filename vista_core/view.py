"""Rerun recordings of an episode and of its replay on a robot (``vista view``).

Rerun is the viewer LeRobot users know (``lerobot-dataset-viz``). One timeline ``t`` (seconds
from the episode's first pose sample; the replay's control ticks on the same clock).

Entities of an episode:

- ``episode/camera/<name>``: the wrist video (JPEG frames, every ``frame_stride``-th);
- ``episode/world/<arm>/path`` (the whole TCP path, tracking frame, m) and ``.../tcp`` (the TCP
  frame moving along it, axes 5 cm);
- ``episode/gripper/<arm>``: gripper width (m, or normalized 0-1);
- ``episode/precheck``: the pre-check verdict at t=0 and each finding at the time it names.

Entities of a replay on a robot (robot world frame, m):

- ``replay/robot/<body>`` (moving, from the replayed joint positions) with its geoms
  ``replay/robot/<body>/geom_<i>`` (boxes, spheres, capsules, cylinders, ellipsoids, meshes);
- ``replay/<arm>/desired`` and ``replay/<arm>/reached``: the TCP paths (line strips) and
  ``.../desired_now`` / ``.../reached_now`` (the current tick's points);
- ``replay/closest_pair``: the closest self-collision pair's witness segment, labelled with the
  pair and its distance;
- ``plots/tracking/<arm>/pos_err_mm`` and ``rot_err_deg``; ``plots/collision/min_distance_mm``;
  ``plots/utilisation/{position,velocity}/<joint>`` (1 = at its limit);
  ``plots/score/{fidelity_<arm>,self_collision}`` (per-tick g values, 0-100);
- ``replay/verdict``: the scores and the cause (text log at t=0 and at the worst tick).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from vista_core.episode import NS_PER_S, Episode

APP_ID = "vista"
TIMELINE = "t"
_T_RE = re.compile(r"t=(-?\d+(?:\.\d+)?)s")


def _rgba(rgb: list[int]) -> int:
    """0xRRGGBBAA (opaque) of an RGB colour (0-255 each)."""
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


def _t0_ns(ep: Episode) -> int:
    return int(min(a.t_ns[0] for a in ep.arms.values() if a.t_ns.size))


def _seconds(t_ns: np.ndarray, t0: int) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - t0) / NS_PER_S


def new_recording(name: str):
    """A rerun recording (not the global one) named ``name``."""
    import rerun as rr

    return rr.RecordingStream(APP_ID, recording_id=name, send_properties=False)


def log_episode(rec, ep: Episode, precheck=None, *, frame_stride: int = 1, max_frames: int = 600,
                jpeg_quality: int = 85, prefix: str = "episode") -> None:
    """Log ``ep`` (video, TCP path, gripper, pre-check findings) into ``rec``."""
    import cv2
    import rerun as rr

    t0 = _t0_ns(ep)
    for arm, track in ep.arms.items():
        ok = track.usable()
        pos = track.position[: ok.size][ok]
        t = _seconds(track.t_ns[: ok.size][ok], t0)
        if pos.shape[0]:
            rec.log(f"{prefix}/world/{arm}/path", rr.LineStrips3D([pos], colors=[[60, 130, 220]], radii=[0.002]), static=True)
            quat = track.quat_xyzw[: ok.size][ok]
            quat = quat / np.linalg.norm(quat, axis=1, keepdims=True)
            rec.log(f"{prefix}/world/{arm}/tcp", rr.TransformAxes3D(axis_length=0.05), static=True)
            rec.send_columns(f"{prefix}/world/{arm}/tcp", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                             columns=rr.Transform3D.columns(translation=pos, quaternion=quat))
        if track.gripper_width is not None and track.gripper_width.size:
            gt = _seconds(track.gripper_t_ns[: track.gripper_width.size], t0)
            w = track.gripper_width[: gt.size]
            keep = np.isfinite(w)
            rec.send_columns(f"{prefix}/gripper/{arm}", indexes=[rr.TimeColumn(TIMELINE, duration=gt[keep])],
                             columns=rr.Scalars.columns(scalars=w[keep]))
    for name, cam in ep.cameras.items():
        n = min(cam.frames.count(), cam.t_ns.size)
        stride = max(frame_stride, -(-n // max_frames))  # at most max_frames frames per camera
        for i in range(0, n, stride):
            frame = cam.frames.read([i])[0]
            ok, jpg = cv2.imencode(".jpg", frame[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
            if not ok:
                continue
            rr.set_time(TIMELINE, duration=float((cam.t_ns[i] - t0) / NS_PER_S), recording=rec)
            rec.log(f"{prefix}/camera/{name}", rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"))
    if precheck is not None:
        rr.set_time(TIMELINE, duration=0.0, recording=rec)
        verdict = "passed" if precheck.passed else "FAILED: " + ", ".join(precheck.reasons)
        rec.log(f"{prefix}/precheck", rr.TextLog(f"pre-check {verdict} ({precheck.n_samples} samples, "
                                                 f"{precheck.duration_s:.2f} s)",
                                                 level=rr.TextLogLevel.INFO if precheck.passed else rr.TextLogLevel.ERROR))
        for d in precheck.details:  # each finding at the time it names (a detail's t= is on the episode clock)
            m = _T_RE.search(d)
            t = float(m.group(1)) - t0 / NS_PER_S if m else 0.0  # details print the raw clock (t_ns / 1e9)
            rr.set_time(TIMELINE, duration=max(0.0, t), recording=rec)
            rec.log(f"{prefix}/precheck", rr.TextLog(d, level=rr.TextLogLevel.WARN))
        for note in precheck.notes:
            rr.set_time(TIMELINE, duration=0.0, recording=rec)
            rec.log(f"{prefix}/precheck", rr.TextLog(f"note: {note}", level=rr.TextLogLevel.INFO))


# -- robot geometry ----------------------------------------------------------------------------

def _geom_archetype(m, g: int):
    """The rerun archetype of MuJoCo geom ``g`` in its own frame (None for planes and height fields)."""
    import mujoco
    import rerun as rr

    kind, size = int(m.geom_type[g]), m.geom_size[g]
    rgba = m.geom_rgba[g]
    color = [[int(255 * c) for c in rgba[:3]] + [255]]
    T = mujoco.mjtGeom
    if kind == T.mjGEOM_BOX:
        return rr.Boxes3D(half_sizes=[size[:3]], colors=color, fill_mode="solid")
    if kind == T.mjGEOM_SPHERE:
        return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=color, fill_mode="solid")
    if kind == T.mjGEOM_ELLIPSOID:
        return rr.Ellipsoids3D(half_sizes=[size[:3]], colors=color, fill_mode="solid")
    if kind == T.mjGEOM_CAPSULE:  # MuJoCo: centred on z, half-length size[1]; rerun: from the origin along +z
        return rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[[0, 0, -size[1]]], colors=color)
    if kind == T.mjGEOM_CYLINDER:
        return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=color, fill_mode="solid")
    if kind == T.mjGEOM_MESH:
        mid = int(m.geom_dataid[g])
        va, vn = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
        fa, fn = int(m.mesh_faceadr[mid]), int(m.mesh_facenum[mid])
        return rr.Mesh3D(vertex_positions=m.mesh_vert[va:va + vn], triangle_indices=m.mesh_face[fa:fa + fn],
                         albedo_factor=color[0])
    return None


def _drawn_geoms(emb) -> list[int]:
    """The robot's geoms to draw: visual ones when the model has them, else its collision geoms."""
    from vista_core.embodiment import COLLISION_GEOM_GROUP

    m = emb.model
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0 and m.geom_rgba[g][3] > 0]
    visual = [g for g in geoms if m.geom_group[g] != COLLISION_GEOM_GROUP]
    return visual or geoms


def log_robot_geometry(rec, emb, prefix: str = "replay/robot") -> list[int]:
    """Log each body's geoms (static, in the body frame); returns the bodies that carry geoms."""
    import rerun as rr

    m = emb.model
    bodies = set()
    for g in _drawn_geoms(emb):
        arche = _geom_archetype(m, g)
        if arche is None:
            continue
        b = int(m.geom_bodyid[g])
        bodies.add(b)
        path = f"{prefix}/{_body_name(m, b)}/geom_{g}"
        q = m.geom_quat[g]
        rec.log(path, rr.Transform3D(translation=m.geom_pos[g], quaternion=[q[1], q[2], q[3], q[0]]), static=True)
        rec.log(path, arche, static=True)
    return sorted(bodies)


def _body_name(m, b: int) -> str:
    import mujoco

    return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body_{b}"


def log_robot_motion(rec, emb, t_s: np.ndarray, qpos: np.ndarray, bodies: list[int], prefix: str = "replay/robot") -> None:
    """Each body's world pose at every tick (forward kinematics of ``qpos``, (T, nq))."""
    import mujoco
    import rerun as rr

    m, d = emb.model, emb.make_data()
    pos = np.zeros((len(t_s), len(bodies), 3))
    quat = np.zeros((len(t_s), len(bodies), 4))
    chain = [b for b in range(2, m.nbody) if m.body_parentid[b] >= 1]
    links = np.zeros((len(t_s), len(chain), 2, 3))
    for k, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        pos[k] = d.xpos[bodies]
        quat[k] = d.xquat[bodies][:, [1, 2, 3, 0]]  # wxyz -> xyzw
        links[k, :, 0], links[k, :, 1] = d.xpos[m.body_parentid[chain]], d.xpos[chain]
    if chain:  # the kinematic chain: a segment from each body's origin to its parent's
        rec.log(f"{prefix}/chain", rr.LineStrips3D.from_fields(colors=[[110, 110, 125]], radii=[0.006]), static=True)
        rec.send_columns(f"{prefix}/chain", indexes=[rr.TimeColumn(TIMELINE, duration=t_s)],
                         columns=rr.LineStrips3D.columns(strips=links.reshape(-1, 2, 3)).partition([len(chain)] * len(t_s)))
    for i, b in enumerate(bodies):
        rec.send_columns(f"{prefix}/{_body_name(m, b)}", indexes=[rr.TimeColumn(TIMELINE, duration=t_s)],
                         columns=rr.Transform3D.columns(translation=pos[:, i], quaternion=quat[:, i]))


def _witness_segments(emb, qpos: np.ndarray, pair_names: list[str], cutoff: float = 0.2) -> np.ndarray:
    """Per tick, the closest points (2, 3) of the named closest body pair (NaN where none)."""
    import mujoco

    m, d = emb.model, emb.make_data()
    by_bodies: dict[str, list[tuple[int, int]]] = {}
    for a, b in emb.collision_pairs:
        by_bodies.setdefault("|".join(emb.pair_names((a, b))), []).append((a, b))
    out = np.full((len(qpos), 2, 3), np.nan)
    fromto = np.zeros(6)
    for k, (q, name) in enumerate(zip(qpos, pair_names)):
        pairs = by_bodies.get(name)
        if not pairs:
            continue
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        best = np.inf
        for a, b in pairs:
            dist = mujoco.mj_geomDistance(m, d, a, b, cutoff, fromto)
            if dist < best:
                best = dist
                out[k] = fromto.reshape(2, 3)
    return out


def log_replay(rec, emb, result, score_params=None, prefix: str = "replay") -> None:
    """Log a replay (an :class:`~vista_core.replay.engine.EpisodeScore` with diagnostics)."""
    import rerun as rr

    from vista_core.replay.diagnostics import diagnostics_table
    from vista_core.scoring.aggregate import ScoreParams

    if result.diagnostics is None:
        raise ValueError("the replay has no diagnostics: run it with ReplayParams(keep_diagnostics=True)")
    p = score_params or ScoreParams()
    d = result.diagnostics
    t = np.asarray(d["t_s"], dtype=float)
    idx = [rr.TimeColumn(TIMELINE, duration=t)]
    table = diagnostics_table(result, emb)
    bodies = log_robot_geometry(rec, emb, f"{prefix}/robot")
    log_robot_motion(rec, emb, t, d["qpos"], bodies, f"{prefix}/robot")
    arms = [k[: -len("_desired")] for k in d if k.endswith("_desired")]
    for arm in arms:
        for kind, color in (("desired", [60, 130, 220]), ("reached", [240, 140, 30])):
            xyz = d[f"{arm}_{kind}"][:, :3]
            rec.log(f"{prefix}/{arm}/{kind}", rr.LineStrips3D([xyz], colors=[color], radii=[0.0015]), static=True)
            rec.send_columns(f"{prefix}/{arm}/{kind}_now", indexes=idx,
                             columns=rr.Points3D.columns(positions=xyz, colors=np.full(len(t), _rgba(color), np.uint32),
                                                         radii=np.full(len(t), 0.008)))
        pe, re_ = d[f"{arm}_pos_err_m"], d[f"{arm}_rot_err_deg"]
        rec.send_columns(f"plots/tracking/{arm}/pos_err_mm", indexes=idx, columns=rr.Scalars.columns(scalars=1000 * pe))
        rec.send_columns(f"plots/tracking/{arm}/rot_err_deg", indexes=idx, columns=rr.Scalars.columns(scalars=re_))
        fid = np.minimum(p.pos_curve(1000 * pe), p.rot_curve(re_))
        rec.send_columns(f"plots/score/fidelity_{arm}", indexes=idx, columns=rr.Scalars.columns(scalars=fid))
    dist = np.asarray(d["min_pair_distance_m"], dtype=float)
    rec.send_columns("plots/collision/min_distance_mm", indexes=idx, columns=rr.Scalars.columns(scalars=1000 * dist))
    rec.send_columns("plots/score/self_collision", indexes=idx, columns=rr.Scalars.columns(scalars=p.collision(dist)))
    for name in table.column_names:
        for kind in ("pos", "vel"):
            if name.startswith(f"{kind}_util_"):
                joint = name[len(f"{kind}_util_"):]
                rec.send_columns(f"plots/utilisation/{'position' if kind == 'pos' else 'velocity'}/{joint}", indexes=idx,
                                 columns=rr.Scalars.columns(scalars=table.column(name).to_numpy()))
    pairs = [str(x) for x in d["min_pair"]]
    seg = _witness_segments(emb, d["qpos"], pairs)
    for k in range(len(t)):
        rr.set_time(TIMELINE, duration=float(t[k]), recording=rec)
        if np.isfinite(seg[k]).all():
            rec.log(f"{prefix}/closest_pair", rr.LineStrips3D([seg[k]], colors=[[230, 30, 30]], radii=[0.004],
                                                              labels=[f"{pairs[k].replace('|', ' - ')}: {1000 * dist[k]:.0f} mm"]))
        else:
            rec.log(f"{prefix}/closest_pair", rr.Clear(recursive=False))
    rr.set_time(TIMELINE, duration=0.0, recording=rec)
    rec.log(f"{prefix}/verdict", rr.TextLog(f"{result.episode_id} on {result.embodiment}: s_tc {result.s_tc:.1f}  s_sr "
                                            f"{result.s_sr:.1f}  s_ef {result.s_ef:.1f}  S {result.S:.1f}",
                                            level=rr.TextLogLevel.INFO))
    m = _T_RE.search(result.cause or "")
    rr.set_time(TIMELINE, duration=float(m.group(1)) if m else 0.0, recording=rec)
    rec.log(f"{prefix}/verdict", rr.TextLog(f"cause: {result.cause}", level=rr.TextLogLevel.WARN))


def blueprint(cameras: list[str], replay: bool):
    """The default layout: the 3-D scene (the replay, else the TCP path) beside the wrist videos,
    the time series below, the text logs at the side."""
    import rerun.blueprint as rrb

    scene = rrb.Spatial3DView(origin="/replay" if replay else "/episode/world", name="replay" if replay else "TCP path")
    videos = [rrb.Spatial2DView(origin=f"/episode/camera/{c}", name=c) for c in cameras]
    plots = ([rrb.TimeSeriesView(origin="/plots/tracking", name="tracking error"),
              rrb.TimeSeriesView(origin="/plots/utilisation", name="joint utilisation (1 = limit)"),
              rrb.TimeSeriesView(origin="/plots/collision", name="closest pair (mm)"),
              rrb.TimeSeriesView(origin="/plots/score", name="per-tick scores")] if replay else [])
    plots.append(rrb.TimeSeriesView(origin="/episode/gripper", name="gripper width"))
    logs = rrb.TextLogView(origin="/", name="pre-check and verdict")
    top = rrb.Horizontal(scene, *([rrb.Vertical(*videos)] if videos else []), logs, column_shares=[3, 2, 1][: 2 + bool(videos)])
    return rrb.Blueprint(rrb.Vertical(top, rrb.Grid(*plots), row_shares=[3, 2]), collapse_panels=True)


class ViewRecording:
    """A rerun recording with its default layout."""

    def __init__(self, stream, layout) -> None:
        self.stream, self.layout = stream, layout

    def save(self, out: Path) -> Path:
        """Write the recording to ``out`` (.rrd)."""
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        self.stream.save(str(out), default_blueprint=self.layout)
        self.stream.flush()
        self.stream.disconnect()
        return out

    def spawn(self) -> None:
        """Open the rerun viewer on this recording."""
        self.stream.spawn(default_blueprint=self.layout)
        self.stream.flush()


def record(ep: Episode, precheck=None, emb=None, result=None, score_params=None, *, name: str | None = None,
           frame_stride: int = 1) -> ViewRecording:
    """A recording of ``ep`` (and of its replay ``result`` on ``emb`` when given)."""
    rec = new_recording(name or ep.episode_id)
    log_episode(rec, ep, precheck, frame_stride=frame_stride)
    replay = emb is not None and result is not None
    if replay:
        log_replay(rec, emb, result, score_params)
    return ViewRecording(rec, blueprint(list(ep.cameras), replay))


def save(rec: ViewRecording, out: Path) -> Path:
    return rec.save(out)
