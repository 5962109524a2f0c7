"""Fisheye conversion: the paper's mapping (known points, monotone, cached remap = formula) and the
lens-driven conversion against OpenCV's own fisheye projection."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from vista_core.vqa.fisheye import (AnalyticFisheye, FisheyeLens, GenerativeEditBackend, IntrinsicsFisheye, paper_maps,
                                    source_radius)


def test_radial_map_fixed_points_and_monotone():
    assert source_radius(0.0) == 0.0
    assert source_radius(1.0) == pytest.approx(1.0, abs=1e-12)  # the disk edge samples the source edge
    rho = np.linspace(0, 1, 1001)
    r = source_radius(rho)
    assert np.all(np.diff(r) > 0)
    assert np.all(r <= rho + 1e-12)  # the centre is magnified: sources lie inside their output radius
    # hand value: rho = 0.5, s = 1.8 -> tan(0.5 * atan 1.8) / 1.8
    assert source_radius(0.5) == pytest.approx(math.tan(0.5 * math.atan(1.8)) / 1.8)


def test_maps_centre_edge_and_outside():
    w = h = 101
    mx, my = paper_maps(w, h, 1.8)
    c = (w - 1) / 2
    assert (mx[50, 50], my[50, 50]) == (pytest.approx(c), pytest.approx(c))  # centre fixed
    # a pixel at normalized radius ~1 on the +x axis samples the source edge (c + R = W - 0.5)
    u = 100  # rho = (100 - 50) / 50.5 < 1
    rho = (u - c) / (w / 2)
    assert mx[50, u] == pytest.approx(c + source_radius(rho) * w / 2, abs=1e-4)
    assert mx[0, 0] == -1 and my[0, 0] == -1  # corner: rho > 1 -> black
    assert paper_maps(w, h, 1.8) is paper_maps(w, h, 1.8)  # computed once per size
    assert not mx.flags.writeable


def test_cached_remap_matches_direct_bilinear_evaluation():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    out = AnalyticFisheye(size=None).remap(img)
    h, w = img.shape[:2]
    cx, cy, R = (w - 1) / 2, (h - 1) / 2, min(w, h) / 2
    f = img.astype(np.float64)
    errs = []
    for v in range(0, h, 3):
        for u in range(0, w, 3):
            dx, dy = (u - cx) / R, (v - cy) / R
            rho = math.hypot(dx, dy)
            if rho > 1:
                assert not out[v, u].any()
                continue
            k = source_radius(rho) / rho if rho > 0 else math.atan(1.8) / 1.8
            x, y = cx + dx * k * R, cy + dy * k * R
            x0, y0 = int(math.floor(x)), int(math.floor(y))
            ax, ay = x - x0, y - y0
            def px(yy, xx):
                return f[yy, xx] if 0 <= yy < h and 0 <= xx < w else np.zeros(3)
            ref = ((1 - ax) * (1 - ay) * px(y0, x0) + ax * (1 - ay) * px(y0, x0 + 1)
                   + (1 - ax) * ay * px(y0 + 1, x0) + ax * ay * px(y0 + 1, x0 + 1))
            quad = np.stack([px(y0, x0), px(y0, x0 + 1), px(y0 + 1, x0), px(y0 + 1, x0 + 1)])
            # OpenCV quantizes bilinear weights to 1/32 per axis: error <= local spread / 32 (two axes) + rounding
            bound = (quad.max(0) - quad.min(0)) * (2 / 32) + 1.0
            errs.append(bool(np.all(np.abs(out[v, u] - ref) <= bound)))
    assert len(errs) > 200
    assert all(errs)


def test_convert_output_size_and_round_disk_for_wide_images():
    img = np.full((120, 200, 3), 255, np.uint8)
    out = AnalyticFisheye().convert(img)
    assert out.shape == (224, 224, 3)
    assert out[112, 112].tolist() == [255, 255, 255] and not out[0, 0].any()
    # the disk is round: symmetric extent along both axes
    row, col = out[112, :, 0] > 128, out[:, 112, 0] > 128
    assert abs(int(row.sum()) - int(col.sum())) <= 2


def test_bad_image_is_a_clear_error():
    with pytest.raises(ValueError, match="uint8 RGB"):
        AnalyticFisheye().convert(np.zeros((10, 10), np.float32))


def test_lens_unproject_inverts_opencv_projection():
    lens = FisheyeLens.from_matrix([[300, 0, 320], [0, 302, 240], [0, 0, 1]], [-0.02, 0.01, -0.003, 0.0005], 640, 480)
    rng = np.random.default_rng(1)
    theta = rng.uniform(0, 1.2, 200)
    phi = rng.uniform(-np.pi, np.pi, 200)
    rays = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    pix_cv, _ = cv2.fisheye.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.asarray(lens.K), np.asarray(lens.D))
    pix_cv = pix_cv.reshape(-1, 2)
    np.testing.assert_allclose(lens.project(rays), pix_cv, atol=1e-6)
    back, valid = lens.unproject(pix_cv[:, 0], pix_cv[:, 1])
    assert valid.all()
    np.testing.assert_allclose(back, rays, atol=1e-7)


def test_intrinsics_conversion_puts_a_dot_where_the_lens_sees_it():
    lens = FisheyeLens.from_matrix([[60, 0, 80], [0, 60, 60], [0, 0, 1]], [0.0, 0.0, 0.0, 0.0], 160, 120)
    src = np.zeros((200, 200, 3), np.uint8)
    f = 100.0  # pinhole focal of a 90 deg source (w/2 / tan 45)
    K = ((f, 0, 99.5), (0, f, 99.5), (0, 0, 1))
    sx, sy = 150, 70
    cv2.circle(src, (sx, sy), 3, (255, 255, 255), -1)
    out = IntrinsicsFisheye(lens, source_K=K, size=None).convert(src)
    ray = np.array([(sx - 99.5) / f, (sy - 99.5) / f, 1.0])
    pu, pv = lens.project(ray)
    ys, xs = np.nonzero(out[..., 0] > 100)
    assert abs(xs.mean() - pu) < 1.0 and abs(ys.mean() - pv) < 1.0
    # rays outside the 90 deg source are black
    assert not out[60, 0].any()


def test_umi_calibration_json(tmp_path):
    data = {"intrinsic_type": "FISHEYE", "image_width": 2704, "image_height": 2028,
            "intrinsics": {"aspect_ratio": 1.0, "focal_length": 796.85, "principal_pt_x": 1354.4, "principal_pt_y": 1011.5,
                           "radial_distortion_1": -0.022, "radial_distortion_2": -0.019, "radial_distortion_3": 0.0017,
                           "radial_distortion_4": -0.00017, "skew": 0.0}}
    p = tmp_path / "gopro.json"
    p.write_text(json.dumps(data))
    lens = FisheyeLens.from_umi_json(p)
    assert lens.K[0][0] == pytest.approx(796.85) and lens.D[3] == pytest.approx(-0.00017)
    small = lens.scaled(676, 507)
    assert small.K[0][2] == pytest.approx(1354.4 / 4)
    data["intrinsic_type"] = "PINHOLE"
    with pytest.raises(ValueError, match="not a fisheye"):
        FisheyeLens.from_umi_json(data)


def test_generative_backend_is_pluggable():
    img = np.zeros((50, 70, 3), np.uint8)
    with pytest.raises(RuntimeError, match="no editing model"):
        GenerativeEditBackend().convert(img)
    seen = {}

    def edit(image, prompt):
        seen["prompt"] = prompt
        return np.full_like(image, 7)

    out = GenerativeEditBackend(edit=edit, size=32).convert(img)
    assert out.shape == (32, 32, 3) and out[0, 0, 0] == 7 and "fisheye" in seen["prompt"]


def test_cli_fisheye(tmp_path):
    src = tmp_path / "in.png"
    cv2.imwrite(str(src), np.full((90, 120, 3), 200, np.uint8))
    out = tmp_path / "out.png"
    r = subprocess.run([sys.executable, "-m", "vista_cli.main", "vqa", "fisheye", str(src), str(out), "--size", "64"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    img = cv2.imread(str(out))
    assert img.shape == (64, 64, 3) and img[32, 32].tolist() == [200, 200, 200] and not img[0, 0].any()
    r = subprocess.run([sys.executable, "-m", "vista_cli.main", "vqa", "fisheye", str(tmp_path / "nope.png"), str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "cannot read" in r.stderr
