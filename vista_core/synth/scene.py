"""A table-top scene seen through an equidistant fisheye wrist camera.

The scene is the plane z = 0 (world frame of :mod:`vista_core.synth.motion`): a checkered table
top on a grey floor, with flat coloured objects lying on it (their footprints are known exactly,
so later stages can compute ground-truth boxes). The camera sits at the TCP and looks along the
TCP's +z axis; its image x axis is TCP +x, image y is TCP +y.

Fisheye model (equidistant): a ray at angle theta from the optical axis lands at radius
``r = f * theta`` pixels from the centre, with ``f = (min(W, H) / 2) / theta_max`` so that the
field of view is ``2 * theta_max`` (default 190 deg, like UMI's GoPro/FastUMI lenses). Pixels
beyond ``theta_max`` are black, as on the real sensor.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from vista_core.rotations import quat_to_matrix


@dataclass(frozen=True)
class SceneObject:
    """A flat rectangle on the table: centre (m), half extents (m), yaw (rad), RGB colour, label."""

    label: str
    center_xy: tuple[float, float]
    half_xy: tuple[float, float]
    yaw: float
    color: tuple[int, int, int]


PALETTE = {
    "red cup": (200, 40, 40),
    "blue block": (40, 70, 200),
    "green sponge": (50, 170, 60),
    "yellow banana": (230, 200, 40),
    "purple towel": (140, 60, 160),
    "orange carrot": (235, 120, 30),
}


@dataclass(frozen=True)
class Scene:
    objects: tuple[SceneObject, ...]
    table_half: tuple[float, float] = (0.45, 0.6)
    table_center: tuple[float, float] = (0.45, 0.0)

    @staticmethod
    def random(rng: np.random.Generator, n_objects: int = 4) -> "Scene":
        labels = rng.choice(list(PALETTE), size=n_objects, replace=False)
        objs = []
        for label in labels:
            objs.append(SceneObject(
                label=str(label),
                center_xy=(float(rng.uniform(0.25, 0.7)), float(rng.uniform(-0.4, 0.4))),
                half_xy=(float(rng.uniform(0.025, 0.06)), float(rng.uniform(0.02, 0.05))),
                yaw=float(rng.uniform(-np.pi, np.pi)),
                color=PALETTE[str(label)],
            ))
        return Scene(objects=tuple(objs))

    def labels(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.int16]:
        """Index into ``objects`` of the object at world points (x, y) on the plane; -1 for none
        (later objects lie on top of earlier ones, as drawn by :meth:`shade`)."""
        out = np.full(np.shape(x), -1, np.int16)
        for k, o in enumerate(self.objects):
            c, s = np.cos(o.yaw), np.sin(o.yaw)
            dx, dy = x - o.center_xy[0], y - o.center_xy[1]
            lx, ly = c * dx + s * dy, -s * dx + c * dy
            out[(np.abs(lx) <= o.half_xy[0]) & (np.abs(ly) <= o.half_xy[1])] = k
        return out

    def shade(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.uint8]:
        """RGB of the plane z = 0 at world points (x, y)."""
        cx, cy = self.table_center
        hx, hy = self.table_half
        on_table = (np.abs(x - cx) <= hx) & (np.abs(y - cy) <= hy)
        checker = ((np.floor(x / 0.05) + np.floor(y / 0.05)) % 2).astype(bool)
        rgb = np.empty(x.shape + (3,), np.uint8)
        rgb[...] = (95, 95, 100)  # floor
        rgb[on_table & checker] = (196, 170, 130)
        rgb[on_table & ~checker] = (176, 150, 112)
        for o in self.objects:
            c, s = np.cos(o.yaw), np.sin(o.yaw)
            dx, dy = x - o.center_xy[0], y - o.center_xy[1]
            lx, ly = c * dx + s * dy, -s * dx + c * dy
            inside = (np.abs(lx) <= o.half_xy[0]) & (np.abs(ly) <= o.half_xy[1])
            rgb[inside] = o.color
        return rgb


@dataclass
class FisheyeCamera:
    width: int = 96
    height: int = 96
    fov_deg: float = 190.0
    _rays: NDArray[np.float64] | None = field(default=None, repr=False)
    _valid: NDArray[np.bool_] | None = field(default=None, repr=False)

    @property
    def focal_px(self) -> float:
        return (min(self.width, self.height) / 2.0) / np.radians(self.fov_deg / 2.0)

    def rays(self) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Unit ray directions in the camera frame ``(H, W, 3)`` and the inside-the-circle mask."""
        if self._rays is None:
            u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
            du, dv = u - self.width / 2.0, v - self.height / 2.0
            r = np.hypot(du, dv)
            theta = r / self.focal_px
            phi = np.arctan2(dv, du)
            st = np.sin(theta)
            self._rays = np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)
            self._valid = theta <= np.radians(self.fov_deg / 2.0)
        return self._rays, self._valid  # type: ignore[return-value]

    def project(self, points_cam: NDArray[np.float64]) -> NDArray[np.float64]:
        """Camera-frame points ``(..., 3)`` -> pixel coordinates ``(..., 2)`` (u right, v down)."""
        p = np.asarray(points_cam, dtype=np.float64)
        theta = np.arctan2(np.linalg.norm(p[..., :2], axis=-1), p[..., 2])
        phi = np.arctan2(p[..., 1], p[..., 0])
        r = self.focal_px * theta
        return np.stack([self.width / 2.0 + r * np.cos(phi), self.height / 2.0 + r * np.sin(phi)], axis=-1)

    def ground_hits(self, position: NDArray[np.float64], quat_xyzw: NDArray[np.float64]):
        """Where each pixel's ray meets the plane z = 0: ``(hit mask, x, y, world directions, valid)``."""
        rays, valid = self.rays()
        R = quat_to_matrix(quat_xyzw)
        d = rays @ R.T  # world directions
        down = (d[..., 2] < -1e-6) & valid
        s = -position[2] / np.where(down, d[..., 2], -1.0)
        x = position[0] + s * d[..., 0]
        y = position[1] + s * d[..., 1]
        return down, x, y, d, valid

    def finger_mask(self) -> NDArray[np.bool_]:
        """Pixels the gripper fingers cover (bottom corners of the view, as on a UMI wrist camera)."""
        h, w = self.height, self.width
        yy, xx = np.mgrid[0:h, 0:w]
        return (yy > 0.78 * h) & ((xx < 0.22 * w) | (xx > 0.78 * w))

    def render(self, scene: Scene, position: NDArray[np.float64], quat_xyzw: NDArray[np.float64]) -> NDArray[np.uint8]:
        """One RGB frame from a camera at ``position`` (m) with orientation ``quat_xyzw``."""
        down, x, y, d, valid = self.ground_hits(position, quat_xyzw)
        img = np.zeros((self.height, self.width, 3), np.uint8)
        shaded = scene.shade(x, y)
        img[down] = shaded[down]
        up = valid & ~down
        # walls / sky: a vertical gradient by elevation
        elev = np.clip(d[..., 2], 0.0, 1.0)
        wall = np.stack([150 + 60 * elev, 160 + 60 * elev, 170 + 70 * elev], axis=-1).astype(np.uint8)
        img[up] = wall[up]
        img[self.finger_mask() & valid] = (30, 30, 34)
        return img

    def label_map(self, scene: Scene, position: NDArray[np.float64], quat_xyzw: NDArray[np.float64]) -> NDArray[np.int16]:
        """Per pixel: index of the scene object seen there, -1 for none, -2 for the fingers."""
        down, x, y, _, valid = self.ground_hits(position, quat_xyzw)
        out = np.full((self.height, self.width), -1, np.int16)
        lab = scene.labels(x, y)
        out[down] = lab[down]
        out[self.finger_mask() & valid] = -2
        return out


class RenderedFrames:
    """Lazy frames: rendered from the camera poses when read (a :class:`~vista_core.episode.FrameSource`)."""

    def __init__(self, scene: Scene, camera: FisheyeCamera, positions: NDArray[np.float64], quats_xyzw: NDArray[np.float64]):
        self.scene, self.camera = scene, camera
        self.positions = np.asarray(positions, dtype=np.float64)
        self.quats = np.asarray(quats_xyzw, dtype=np.float64)

    def count(self) -> int:
        return int(self.positions.shape[0])

    def read(self, indices: Sequence[int]) -> NDArray[np.uint8]:
        idx = [int(i) for i in indices]
        if not idx:
            return np.zeros((0, self.camera.height, self.camera.width, 3), np.uint8)
        for i in idx:
            if not 0 <= i < self.count():
                raise IndexError(f"frame {i} out of range [0, {self.count()})")
        return np.stack([self.camera.render(self.scene, self.positions[i], self.quats[i]) for i in idx])

    def describe(self) -> str:
        return f"rendered fisheye {self.camera.width}x{self.camera.height}, {self.count()} frames"
