"""Ground-truth annotator for synthetic episodes: answers computed from the scene geometry.

It replies in exactly the format a VLM is asked for (same JSON, same counts, absolute pixel
coordinates), so its replies go through the same cleaning as a model's. From a frame's
:class:`~vista_core.synth.truth.FrameTruth` it renders the per-pixel object map; an object is
visible when at least ``min_pixels`` of its pixels are seen (not hidden by the fingers or another
object). Boxes are the pixel-edge bounds of the visible pixels ``[min col, min row, max col + 1,
max row + 1]`` (so every visible point of the object lies inside); points are pixel centres of
visible pixels or projections of on-object points that are themselves visible.

Spatial terms follow the camera frame (x right in the image, y down, z = depth along the optical
axis): "left of" compares camera x of the object centres (margin 1 cm), "closer" compares their
distances to the camera (margin 1 cm). Distances are between object centres on the table, in cm.
A subset the frame cannot support (no visible object for grounding) is abstained from (``None``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vista_core.rotations import quat_to_matrix
from vista_core.synth.truth import FrameTruth

MARGIN_M = 0.01


@dataclass
class _Obj:
    label: str
    center_w: NDArray[np.float64]
    center_c: NDArray[np.float64]
    pixels: NDArray[np.int64]  # (n, 2) rows of (row, col)
    box: list[float]
    dist: float
    obj: Any

    @property
    def centroid(self) -> list[float]:
        r, c = self.pixels.mean(axis=0)
        # snap to the visible pixel closest to the centroid
        k = int(np.argmin((self.pixels[:, 0] - r) ** 2 + (self.pixels[:, 1] - c) ** 2))
        return [float(self.pixels[k, 1]) + 0.5, float(self.pixels[k, 0]) + 0.5]


def _phrase(names: list[str]) -> str:
    names = [f"the {n}" for n in names]
    if not names:
        return "nothing"
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _a(label: str) -> str:
    return ("an " if label[0] in "aeiou" else "a ") + label


class GroundTruthAnnotator:
    """Deterministic answers from the synthetic scene (no model, no network)."""

    name = "groundtruth"
    coords = "absolute"

    def __init__(self, min_pixels: int = 4):
        self.min_pixels = min_pixels

    # ------------------------------------------------------------------ geometry
    def visible_objects(self, truth: FrameTruth) -> list[_Obj]:
        """Visible objects, ordered left to right in the image."""
        labels = truth.camera.label_map(truth.scene, truth.position, truth.quat_xyzw)
        R = quat_to_matrix(truth.quat_xyzw)
        out = []
        for k, o in enumerate(truth.scene.objects):
            pix = np.argwhere(labels == k)
            if pix.shape[0] < self.min_pixels:
                continue
            cw = np.array([o.center_xy[0], o.center_xy[1], 0.0])
            cc = R.T @ (cw - truth.position)
            box = [float(pix[:, 1].min()), float(pix[:, 0].min()), float(pix[:, 1].max() + 1), float(pix[:, 0].max() + 1)]
            out.append(_Obj(o.label, cw, cc, pix, box, float(np.linalg.norm(cc)), o))
        out.sort(key=lambda ob: ob.center_c[0])
        return out

    def _project_visible(self, truth: FrameTruth, labels: NDArray[np.int16], k: int, p_world: NDArray[np.float64]) -> list[float] | None:
        R = quat_to_matrix(truth.quat_xyzw)
        uv = truth.camera.project(R.T @ (p_world - truth.position))
        u, v = float(uv[0]), float(uv[1])
        col, row = int(np.floor(u)), int(np.floor(v))
        if not (0 <= row < labels.shape[0] and 0 <= col < labels.shape[1]) or labels[row, col] != k:
            return None
        return [round(u, 1), round(v, 1)]

    # ------------------------------------------------------------------ replies
    def annotate(self, subset: str, truth: FrameTruth, task: str = "") -> str | None:
        """The reply for ``subset`` as JSON text (plain text for captions), or None to abstain."""
        objs = self.visible_objects(truth)
        make = getattr(self, f"_{subset}")
        return make(objs, truth, task)

    def _captioning(self, objs: list[_Obj], truth: FrameTruth, task: str) -> str:
        if not objs:
            return "The wrist camera looks down at a checkered table top with no objects in view; the gripper fingers frame the lower corners."
        text = f"The wrist camera looks down at a checkered table top holding {', '.join(_a(o.label) for o in objs)}."
        if len(objs) >= 2:
            text += f" From left to right: {_phrase([o.label for o in objs])}."
        near = min(objs, key=lambda o: o.dist)
        text += f" The {near.label} is the closest object to the camera. The gripper fingers frame the lower corners."
        return text

    def _scene_state(self, objs: list[_Obj], truth: FrameTruth, task: str) -> str:
        w = truth.camera.width
        if objs:
            near = min(objs, key=lambda o: o.dist)
            side = "left" if near.center_c[0] < -MARGIN_M else "right" if near.center_c[0] > MARGIN_M else "straight ahead"
            qa = [
                ("Which objects can you see in this image?", f"{_phrase([o.label for o in objs]).capitalize()}."),
                (f"Which way should the gripper move to get over the {near.label}?",
                 f"Towards the {side} of the view; the {near.label} is about {100 * near.dist:.0f} cm from the camera."
                 if side != "straight ahead" else f"Straight down; the {near.label} is about {100 * near.dist:.0f} cm below the camera."),
                ("Which object must the gripper be most careful not to bump into right now?", f"The {near.label}, the closest object to the camera."),
                (f"If the {objs[-1].label} were taken away, how many objects would still be in view?", f"{len(objs) - 1}."),
            ]
        else:
            qa = [
                ("Which objects can you see in this image?", "None; only the empty table top is visible."),
                ("What has to happen before the gripper can grasp anything?", "The gripper has to move until an object comes into view."),
                ("Is there anything the gripper could collide with in this view?", "No object is in view, only the table surface."),
                ("If an object were placed in the centre of the view, how would the motion change?",
                 f"The gripper would descend along its camera axis towards the image centre near pixel {w // 2}."),
            ]
        return json.dumps([{"Question": q, "Answer": a} for q, a in qa])

    def _object_grounding(self, objs: list[_Obj], truth: FrameTruth, task: str) -> str | None:
        if not objs:
            return None
        def ans(*os_: _Obj) -> list[dict[str, Any]]:
            return [{"bbox_2d": o.box, "label": o.label} for o in os_]
        direct_forms = ["Detect the {} in the image.", "Detect where the {} is in this view.", "Detect the {} on the table.",
                        "Detect the {} and outline it.", "Detect every part of the {} that is visible."]
        qa: list[tuple[str, Any]] = []
        for i, form in enumerate(direct_forms[:4]):
            o = objs[i % len(objs)]
            qa.append((form.format(o.label), ans(o)))
        if len(objs) >= 2:
            qa.append((f"Detect the {objs[0].label} and the {objs[-1].label}.", ans(objs[0], objs[-1])))
        else:
            qa.append((direct_forms[4].format(objs[0].label), ans(objs[0])))
        near = min(objs, key=lambda o: o.dist)
        far = max(objs, key=lambda o: o.dist)
        qa.append(("Detect the leftmost object on the table.", ans(objs[0])))
        qa.append(("Detect the object closest to the camera.", ans(near)))
        if len(objs) >= 2:
            qa.append((f"Detect the object to the right of the {objs[0].label}.", ans(objs[1])))
        else:
            qa.append(("Detect the object farthest from the camera.", ans(far)))
        words = set(task.lower().replace(",", " ").split())
        mentioned = [o for o in objs if set(o.label.split()) & words]
        target = mentioned[0] if mentioned else near
        qa.append(("Detect the object the task is about.", ans(target)))
        qa.append(("Detect everything the gripper could pick up here.", ans(*objs)))
        return json.dumps([{"Question": q, "Answer": a} for q, a in qa])

    def _interaction_grounding(self, objs: list[_Obj], truth: FrameTruth, task: str) -> str | None:
        if not objs:
            return None
        labels = truth.camera.label_map(truth.scene, truth.position, truth.quat_xyzw)
        index = {id(o): list(truth.scene.objects).index(o.obj) for o in objs}
        a, b = objs[0], objs[-1]

        def centre(o: _Obj) -> list[float]:
            p = self._project_visible(truth, labels, index[id(o)], o.center_w)
            return p if p is not None else o.centroid

        def extreme(o: _Obj, key) -> list[float]:
            k = int(np.argmax(key(o.pixels)))
            return [float(o.pixels[k, 1]) + 0.5, float(o.pixels[k, 0]) + 0.5]

        qa: list[tuple[str, Any]] = [
            (f"Which point on the {a.label} should the gripper grasp to lift it?", [centre(a)]),
            (f"Which point on the {b.label} is best for pushing it?", [centre(b)]),
            (f"If the gripper lowered the {a.label} onto the {b.label}, which point would it rest on?", [centre(b)]),
            (f"Which point on the {b.label} would the fingers touch first?", [centre(b)]),
            (f"Which point is the leftmost visible point of the {a.label}?", [extreme(a, lambda p: -p[:, 1])]),
            (f"Which point is the lowest visible point of the {b.label} in the image?", [extreme(b, lambda p: p[:, 0])]),
        ]
        if len(objs) >= 2:
            mid = [round((centre(a)[0] + centre(b)[0]) / 2, 1), round((centre(a)[1] + centre(b)[1]) / 2, 1)]
            qa.append((f"Which point lies halfway between the {a.label} and the {b.label} in the image?", [mid]))
            qa.append((f"If a new object went between the {a.label} and the {b.label}, which point should it go to?", [mid]))
        else:
            qa.append((f"Which point is the rightmost visible point of the {a.label}?", [extreme(a, lambda p: p[:, 1])]))
            qa.append((f"Which point is the highest visible point of the {a.label} in the image?", [extreme(a, lambda p: -p[:, 0])]))
        qa.append((f"Which point marks the centre of the {a.label}'s top surface?", [centre(a)]))
        ends = []
        o = b.obj
        axis = np.array([np.cos(o.yaw), np.sin(o.yaw), 0.0]) if o.half_xy[0] >= o.half_xy[1] else np.array([-np.sin(o.yaw), np.cos(o.yaw), 0.0])
        half = max(o.half_xy) * 0.8
        for sgn in (-1, 1):
            p = self._project_visible(truth, labels, index[id(b)], b.center_w + sgn * half * axis)
            if p is not None:
                ends.append(p)
        qa.append((f"Which points mark the two ends of the {b.label}'s long side?", ends or [centre(b)]))
        return json.dumps([{"Question": q, "Answer": [{"point_2d": p} for p in pts]} for q, pts in qa])

    def _spatial_reasoning(self, objs: list[_Obj], truth: FrameTruth, task: str) -> str | None:
        if not objs:
            return None
        w = truth.camera.width
        left_half = sum(1 for o in objs if o.centroid[0] < w / 2)
        qa: list[tuple[str, str]] = [
            ("How many objects are lying on the table in view?", f"{len(objs)}."),
            ("How many of the visible objects are in the left half of the picture?", f"{left_half}."),
        ]
        if len(objs) >= 2:
            a, b = objs[0], objs[-1]
            near = min(objs, key=lambda o: o.dist)
            far = max(objs, key=lambda o: o.dist)
            d_ab = float(np.linalg.norm(a.center_w - b.center_w))
            qa += [
                (f"Is the {a.label} to the left or the right of the {b.label}?", "To the left."),
                (f"Seen from the gripper, is the {b.label} on the left or the right of the {a.label}?", "On the right."),
                (f"Roughly how far apart are the {a.label} and the {b.label}?", f"About {100 * d_ab:.0f} cm between their centres."),
                (f"How far is the {near.label} from the camera?", f"About {100 * near.dist:.0f} cm."),
                ("Which visible object is closest to the camera?", f"The {near.label}."),
                ("Which visible object is farthest from the camera?", f"The {far.label}."),
            ]
        else:
            a = objs[0]
            side = "left" if a.center_c[0] < 0 else "right"
            hx, hy = a.obj.half_xy
            qa += [
                (f"Is the {a.label} left or right of the gripper's axis?", f"{side.capitalize()} of it."),
                (f"Would the gripper have to move left or right to centre on the {a.label}?", f"{side.capitalize()}."),
                (f"How far is the {a.label} from the camera?", f"About {100 * a.dist:.0f} cm."),
                (f"How far is the {a.label} from the point straight below the camera?",
                 f"About {100 * float(np.hypot(a.center_c[0], a.center_c[1])):.0f} cm."),
                (f"About how big is the {a.label}?", f"About {200 * hx:.0f} by {200 * hy:.0f} cm."),
                (f"Is the {a.label} wider than the gripper opening of 8.5 cm?", "Yes." if 2 * min(hx, hy) > 0.085 else "No."),
            ]
        return json.dumps([{"Question": q, "Answer": a_} for q, a_ in qa])
