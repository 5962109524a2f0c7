"""The synthetic generator: known motion profiles, human speeds, determinism, camera geometry."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from vista_core.rotations import quat_angle_between
from vista_core.synth.generate import SynthConfig, synth_episode
from vista_core.synth.motion import DOWN_XYZW, min_jerk
from vista_core.synth.scene import FisheyeCamera, Scene, SceneObject


def test_min_jerk_profile():
    u = np.linspace(0, 1, 1001)
    s = min_jerk(u)
    assert s[0] == 0 and s[-1] == 1 and abs(s[500] - 0.5) < 1e-12
    v = np.gradient(s, u)
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3 and abs(v.max() - 1.875) < 1e-3
    assert (np.diff(s) >= 0).all()


@given(st.integers(0, 10_000))
def test_speeds_are_human(seed):
    ep = synth_episode(seed, SynthConfig(image_size=8, n_waypoints=3, fps=60.0))
    for arm in ep.arms.values():
        v = np.linalg.norm(np.diff(arm.position, axis=0), axis=1) * 60.0
        assert v.max() <= 0.6 + 0.02
        assert np.all(arm.position[:, 2] > 0.05)  # above the table
        g = arm.gripper_width
        assert g.min() >= 0.02 - 1e-9 and g.max() <= 0.085 + 1e-9
        assert g.max() - g.min() > 0.06  # at least one close (or reopen) event per hand


def test_deterministic_and_seed_dependent():
    a, b = synth_episode(5), synth_episode(5)
    assert a.content_hash() == b.content_hash()
    np.testing.assert_array_equal(a.cameras["left_wrist"].frames.read([10]), b.cameras["left_wrist"].frames.read([10]))
    assert synth_episode(6).content_hash() != a.content_hash()


def test_starts_pointing_down_and_moves():
    ep = synth_episode(2)
    for arm in ep.arms.values():
        assert quat_angle_between(arm.quat_xyzw[0], DOWN_XYZW) < 1e-9
        assert np.ptp(arm.position, axis=0).max() > 0.05


def test_fisheye_projection_matches_rendering():
    """An object straight below a down-looking camera appears at the image centre; the projected
    centre of an off-axis object lands on a pixel of its colour."""
    cam = FisheyeCamera(width=200, height=200)
    obj = SceneObject("red cup", (0.55, 0.1), (0.03, 0.03), 0.0, (200, 40, 40))
    scene = Scene(objects=(obj,))
    pos = np.array([0.5, 0.0, 0.3])
    img = cam.render(scene, pos, DOWN_XYZW)
    # the camera frame of DOWN: x = world x, y = -world y, z = -world z
    p_cam = np.array([0.55 - 0.5, -(0.1 - 0.0), 0.3])
    u, v = cam.project(p_cam)
    assert tuple(img[int(v), int(u)]) == (200, 40, 40)
    assert tuple(img[0, 0]) == (0, 0, 0)  # outside the fisheye circle
    centre = cam.project(np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(centre, [100, 100])


def test_load_truth_reads_the_sidecar_as_it_is_now_and_hands_out_copies(tmp_path):
    import json

    import pytest

    from vista_core.synth.truth import load_truth, sidecar_path

    container = tmp_path / "c.zarr.zip"
    side = sidecar_path(container)
    side.write_text(json.dumps({"version": 1, "episodes": [{"strain": {"kind": "none"}}, {"strain": {"kind": "reach"}}]}))
    assert load_truth(container, "c.zarr.zip#1") == {"strain": {"kind": "reach"}}
    load_truth(container, "c.zarr.zip#0")["strain"]["kind"] = "changed by a caller"
    assert load_truth(container, "c.zarr.zip#0") == {"strain": {"kind": "none"}}  # the kept parse is not the caller's
    assert load_truth(container, "c.zarr.zip#2") is None
    side.write_text(json.dumps({"version": 1, "episodes": [{"strain": {"kind": "speed", "speed_factor": 2.0}}]}))
    assert load_truth(container, "c.zarr.zip#0") == {"strain": {"kind": "speed", "speed_factor": 2.0}}  # rewritten: read again
    side.write_text(json.dumps({"version": 9, "episodes": []}))
    with pytest.raises(ValueError, match="unsupported scene sidecar version 9"):
        load_truth(container, "c.zarr.zip#0")
