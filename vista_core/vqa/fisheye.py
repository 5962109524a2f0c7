"""Perspective -> fisheye image conversion (for the spatial-diversity supplement).

Three backends behind one interface (:class:`FisheyeBackend`):

- :class:`AnalyticFisheye` -- the paper's mapping (appendix). For an output pixel ``(u, v)`` of a
  ``W x H`` image with centre ``(c_x, c_y)`` and ``R = min(W, H) / 2``::

      rho     = sqrt(((u - c_x) / R)^2 + ((v - c_y) / R)^2)
      rho_src = tan(rho * atan(s)) / s                     (s = 1.8 by default)
      (u_src, v_src) = (c_x, c_y) + (u - c_x, v - c_y) * rho_src / rho

  ``rho > 1`` is black, sampling is bilinear (``cv2.remap``), then the result is resized to
  ``size x size`` with ``INTER_AREA``. ``rho_src`` is increasing in ``rho``, equals 0 at the
  centre (which stays fixed) and 1 at ``rho = 1`` (the disk edge samples the source edge). For a
  non-square image the black margins beyond the disk are cropped to the central ``2R x 2R``
  square before the resize, so the disk stays round (identical to the paper for square images).
  The maps depend only on ``(W, H, s)`` and are computed once and cached.
- :class:`IntrinsicsFisheye` -- what a real lens would see: OpenCV's fisheye (Kannala-Brandt)
  model ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
  ``(u, v) = K (theta_d / r) (x, y)``, inverted per output pixel by Newton's method; each ray is
  projected into the perspective source with its pinhole intrinsics (or a horizontal FOV).
  Rays outside the source image are black. :meth:`FisheyeLens.from_umi_json` reads UMI's GoPro
  calibration JSON.
- :class:`GenerativeEditBackend` -- a pluggable image-editing model (e.g. FLUX.2) behind a
  callable; the project ships the interface and the editing prompt, not the model.

Images are ``uint8`` RGB ``(H, W, 3)``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

DEFAULT_STRENGTH = 1.8
DEFAULT_SIZE = 224


class FisheyeBackend(Protocol):
    """Turns one perspective RGB image into a fisheye-style RGB image."""

    name: str

    def convert(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        ...


def source_radius(rho: NDArray[np.float64] | float, strength: float = DEFAULT_STRENGTH) -> NDArray[np.float64]:
    """The paper's radial map: ``rho_src = tan(rho * atan(s)) / s`` (normalized radii)."""
    if strength <= 0:
        raise ValueError(f"fisheye strength must be positive, got {strength}")
    return np.tan(np.asarray(rho, dtype=np.float64) * math.atan(strength)) / strength


@lru_cache(maxsize=32)
def paper_maps(width: int, height: int, strength: float = DEFAULT_STRENGTH) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """``cv2.remap`` maps (x, y) for a ``width x height`` image; ``-1`` (black) outside the disk.

    Pixel centres are at integer coordinates (OpenCV's convention); ``c = ((W - 1) / 2, (H - 1) / 2)``.
    Cached per ``(width, height, strength)``; the arrays are read-only.
    """
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    r = min(width, height) / 2.0
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    dx, dy = (u - cx) / r, (v - cy) / r
    rho = np.hypot(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(rho > 1e-12, source_radius(np.minimum(rho, 1.0), strength) / np.maximum(rho, 1e-12),
                         math.atan(strength) / strength)  # the limit at the centre
    map_x = (cx + dx * scale * r).astype(np.float32)
    map_y = (cy + dy * scale * r).astype(np.float32)
    outside = rho > 1.0
    map_x[outside] = -1.0
    map_y[outside] = -1.0
    map_x.setflags(write=False)
    map_y.setflags(write=False)
    return map_x, map_y


def _crop_to_disk(img: NDArray[np.uint8]) -> NDArray[np.uint8]:
    h, w = img.shape[:2]
    side = min(w, h)
    x0, y0 = (w - side) // 2, (h - side) // 2
    return img[y0:y0 + side, x0:x0 + side]


def _check_image(image: Any) -> NDArray[np.uint8]:
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError(f"expected a uint8 RGB image (H, W, 3), got dtype {img.dtype} shape {img.shape}")
    return img


@dataclass
class AnalyticFisheye:
    """The paper's perspective -> fisheye mapping (see module doc)."""

    strength: float = DEFAULT_STRENGTH
    size: int | None = DEFAULT_SIZE  # output side (px); None keeps the 2R x 2R crop
    name: str = "analytic"

    def remap(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The warped image at the source size (before crop and resize)."""
        img = _check_image(image)
        mx, my = paper_maps(img.shape[1], img.shape[0], float(self.strength))
        return cv2.remap(img, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))

    def convert(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        out = _crop_to_disk(self.remap(image))
        if self.size is not None and out.shape[:2] != (self.size, self.size):
            out = cv2.resize(out, (self.size, self.size), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(out)


@dataclass(frozen=True)
class FisheyeLens:
    """OpenCV fisheye intrinsics: ``K`` (3x3, px), ``D`` = (k1, k2, k3, k4), image size (px)."""

    K: tuple[tuple[float, float, float], ...]
    D: tuple[float, float, float, float]
    width: int
    height: int

    @staticmethod
    def from_matrix(K: Any, D: Any, width: int, height: int) -> "FisheyeLens":
        k = np.asarray(K, dtype=np.float64).reshape(3, 3)
        d = np.asarray(D, dtype=np.float64).reshape(-1)
        if d.shape != (4,):
            raise ValueError(f"fisheye distortion needs 4 coefficients (k1..k4), got {d.shape[0]}")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ValueError("fisheye focal lengths must be positive")
        return FisheyeLens(tuple(tuple(float(x) for x in row) for row in k), tuple(float(x) for x in d), int(width), int(height))  # type: ignore[arg-type]

    @staticmethod
    def from_umi_json(path_or_dict: str | Path | dict[str, Any]) -> "FisheyeLens":
        """UMI/OpenICC calibration JSON (``intrinsic_type: FISHEYE``): ``fx = focal_length``,
        ``fy = focal_length * aspect_ratio``, principal point, ``radial_distortion_1..4``."""
        data = path_or_dict if isinstance(path_or_dict, dict) else json.loads(Path(path_or_dict).read_text())
        if data.get("intrinsic_type") != "FISHEYE":
            raise ValueError(f"not a fisheye calibration (intrinsic_type={data.get('intrinsic_type')!r})")
        try:
            i = data["intrinsics"]
            f = float(i["focal_length"])
            fy = f * float(i.get("aspect_ratio", 1.0))
            K = [[f, float(i.get("skew", 0.0)), float(i["principal_pt_x"])], [0.0, fy, float(i["principal_pt_y"])], [0, 0, 1]]
            D = [float(i[f"radial_distortion_{k}"]) for k in range(1, 5)]
            return FisheyeLens.from_matrix(K, D, int(data["image_width"]), int(data["image_height"]))
        except KeyError as exc:
            raise ValueError(f"fisheye calibration JSON lacks {exc}") from None

    def scaled(self, width: int, height: int) -> "FisheyeLens":
        """The same lens at another resolution (same aspect ratio assumed)."""
        sx, sy = width / self.width, height / self.height
        k = np.asarray(self.K)
        k2 = np.array([[k[0, 0] * sx, k[0, 1] * sx, k[0, 2] * sx], [0, k[1, 1] * sy, k[1, 2] * sy], [0, 0, 1]])
        return FisheyeLens.from_matrix(k2, self.D, width, height)

    def unproject(self, u: NDArray[np.float64], v: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Pixel coordinates -> unit rays ``(..., 3)`` in the camera frame (z forward) and a
        validity mask (Newton converged, theta monotone region)."""
        k = np.asarray(self.K)
        fx, skew, cx, fy, cy = k[0, 0], k[0, 1], k[0, 2], k[1, 1], k[1, 2]
        yd = (v - cy) / fy
        xd = (u - cx - skew * yd) / fx
        theta_d = np.hypot(xd, yd)
        k1, k2, k3, k4 = self.D
        theta = theta_d.copy()
        for _ in range(20):
            t2 = theta * theta
            f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
            df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            theta = theta - f / np.where(np.abs(df) > 1e-9, df, 1e-9)
        t2 = theta * theta
        resid = np.abs(theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d)
        slope = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        valid = (resid < 1e-6) & (slope > 0) & (theta >= 0) & (theta < math.pi)
        phi = np.arctan2(yd, xd)
        st = np.sin(theta)
        rays = np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)
        return rays, valid

    def project(self, rays: NDArray[np.float64]) -> NDArray[np.float64]:
        """Camera-frame rays/points ``(..., 3)`` -> pixels ``(..., 2)`` (the forward model)."""
        p = np.asarray(rays, dtype=np.float64)
        r = np.hypot(p[..., 0], p[..., 1])
        theta = np.arctan2(r, p[..., 2])
        k1, k2, k3, k4 = self.D
        t2 = theta * theta
        theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        scale = np.where(r > 1e-12, theta_d / np.maximum(r, 1e-12), 1.0)
        xd, yd = p[..., 0] * scale, p[..., 1] * scale
        k = np.asarray(self.K)
        return np.stack([k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]], axis=-1)


@dataclass
class IntrinsicsFisheye:
    """Render a perspective image as the fisheye ``lens`` would see the same scene.

    The source is a pinhole camera with intrinsics ``source_K`` (3x3, px) or, if not given, a
    horizontal field of view ``source_hfov_deg`` with the principal point at the image centre;
    both cameras share the optical axis. Output at ``output_width`` (the lens is rescaled, aspect
    kept), then resized to ``size x size`` (INTER_AREA) when ``size`` is set.
    """

    lens: FisheyeLens
    source_hfov_deg: float = 90.0
    source_K: tuple[tuple[float, ...], ...] | None = None
    output_width: int | None = None
    size: int | None = DEFAULT_SIZE
    name: str = "intrinsics"
    _cache: dict[tuple[int, int], tuple[NDArray[np.float32], NDArray[np.float32]]] = field(default_factory=dict, repr=False)

    def _source_K(self, w: int, h: int) -> NDArray[np.float64]:
        if self.source_K is not None:
            return np.asarray(self.source_K, dtype=np.float64).reshape(3, 3)
        if not 0 < self.source_hfov_deg < 180:
            raise ValueError(f"source_hfov_deg must lie in (0, 180), got {self.source_hfov_deg}")
        f = (w / 2.0) / math.tan(math.radians(self.source_hfov_deg) / 2.0)
        return np.array([[f, 0, (w - 1) / 2.0], [0, f, (h - 1) / 2.0], [0, 0, 1]])

    def maps(self, src_w: int, src_h: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``cv2.remap`` maps from the output fisheye grid into the source (cached per source size)."""
        key = (src_w, src_h)
        if key not in self._cache:
            out_w = self.output_width or self.lens.width
            out_h = int(round(out_w * self.lens.height / self.lens.width))
            lens = self.lens.scaled(out_w, out_h)
            u, v = np.meshgrid(np.arange(out_w, dtype=np.float64), np.arange(out_h, dtype=np.float64))
            rays, valid = lens.unproject(u, v)
            ks = self._source_K(src_w, src_h)
            front = valid & (rays[..., 2] > 1e-6)
            z = np.where(front, rays[..., 2], 1.0)
            xs = ks[0, 0] * rays[..., 0] / z + ks[0, 1] * rays[..., 1] / z + ks[0, 2]
            ys = ks[1, 1] * rays[..., 1] / z + ks[1, 2]
            inside = front & (xs >= -0.5) & (xs <= src_w - 0.5) & (ys >= -0.5) & (ys <= src_h - 0.5)
            mx = np.where(inside, xs, -1.0).astype(np.float32)
            my = np.where(inside, ys, -1.0).astype(np.float32)
            self._cache[key] = (mx, my)
        return self._cache[key]

    def convert(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        img = _check_image(image)
        mx, my = self.maps(img.shape[1], img.shape[0])
        out = cv2.remap(img, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        if self.size is not None:
            out = cv2.resize(_crop_to_disk(out), (self.size, self.size), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(out)


#: Our editing instruction for generative backends (wording ours; requirements from the paper).
GENERATIVE_EDIT_PROMPT = (
    "Re-render this photograph as if it had been taken by a wide-angle fisheye lens of about 150 degrees "
    "field of view, pointing in exactly the same direction. Keep every object, its identity and the "
    "relative positions of objects unchanged, above all near the centre. Bend straight lines more and more "
    "towards the border and almost not at all in the middle. Where the wider view shows more than the "
    "original frame, continue the existing scene plausibly; do not invent new objects, remove important ones, "
    "change the lighting, or use stylised effects such as tiny-planet or mirror-ball looks."
)


@dataclass
class GenerativeEditBackend:
    """An image-editing model behind ``edit(image, prompt) -> image`` (e.g. a FLUX.2 pipeline).

    The project ships no generative model; plug one in by passing ``edit``. The output is resized
    to ``size x size`` (INTER_AREA) like the analytic route.
    """

    edit: Callable[[NDArray[np.uint8], str], NDArray[np.uint8]] | None = None
    prompt: str = GENERATIVE_EDIT_PROMPT
    size: int | None = DEFAULT_SIZE
    name: str = "generative"

    def convert(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        img = _check_image(image)
        if self.edit is None:
            raise RuntimeError("the generative fisheye backend has no editing model: pass edit=callable(image, prompt)")
        out = _check_image(self.edit(img, self.prompt))
        if self.size is not None and out.shape[:2] != (self.size, self.size):
            out = cv2.resize(out, (self.size, self.size), interpolation=cv2.INTER_AREA)
        return out


def backend_from_config(kind: str = "analytic", *, strength: float = DEFAULT_STRENGTH, size: int | None = DEFAULT_SIZE,
                        lens_json: str | None = None, source_hfov_deg: float = 90.0) -> FisheyeBackend:
    """A backend by name: ``analytic`` (paper) or ``intrinsics`` (needs ``lens_json``)."""
    if kind == "analytic":
        return AnalyticFisheye(strength=strength, size=size)
    if kind == "intrinsics":
        if not lens_json:
            raise ValueError("the intrinsics fisheye backend needs a lens calibration JSON (lens_json)")
        return IntrinsicsFisheye(FisheyeLens.from_umi_json(lens_json), source_hfov_deg=source_hfov_deg, size=size)
    if kind == "generative":
        return GenerativeEditBackend(size=size)
    raise ValueError(f"unknown fisheye backend '{kind}' (known: analytic, intrinsics, generative)")
