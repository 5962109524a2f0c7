"""Quaternion helpers: known values and properties (hypothesis)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from vista_core import rotations as R

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
quats = arrays(np.float64, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-3)
rotvecs = arrays(np.float64, 3, elements=st.floats(-3.1, 3.1, allow_nan=False))


def test_known_rotation_vector():
    q = R.rotvec_to_quat([0, 0, np.pi / 2])
    np.testing.assert_allclose(q, [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(R.rotvec_to_quat([0, 0, 0]), [0, 0, 0, 1])


def test_angle_between_known():
    a = R.rotvec_to_quat([0, 0, 0])
    b = R.rotvec_to_quat([np.radians(20), 0, 0])
    assert abs(np.degrees(R.quat_angle_between(a, b)) - 20.0) < 1e-9
    # sign invariance: q and -q are one rotation
    assert abs(np.degrees(R.quat_angle_between(a, -b)) - 20.0) < 1e-9


def test_wxyz_round_trip():
    q = np.array([0.1, 0.2, 0.3, 0.9])
    np.testing.assert_array_equal(R.wxyz_to_xyzw(R.xyzw_to_wxyz(q)), q)
    np.testing.assert_array_equal(R.xyzw_to_wxyz(q), [0.9, 0.1, 0.2, 0.3])


@given(quats)
def test_normalize_is_unit_and_canonical(q):
    n = R.normalize(q)
    assert abs(np.linalg.norm(n) - 1) < 1e-12
    assert n[3] >= 0
    # same rotation as the input
    assert R.quat_angle_between(n, q / np.linalg.norm(q)) < 1e-6


@given(rotvecs)
def test_rotvec_round_trip_matches_scipy(rv):
    q = R.rotvec_to_quat(rv)
    ref = Rotation.from_rotvec(rv).as_quat()
    assert R.quat_angle_between(q, ref) < 1e-7
    back = R.quat_to_rotvec(q)
    assert R.quat_angle_between(R.rotvec_to_quat(back), q) < 1e-7


@given(quats, quats)
def test_multiply_matches_matrices(a, b):
    ab = R.quat_multiply(R.normalize(a), R.normalize(b))
    np.testing.assert_allclose(R.quat_to_matrix(ab), R.quat_to_matrix(a) @ R.quat_to_matrix(b), atol=1e-9)


@settings(max_examples=50)
@given(quats, quats, st.floats(0, 1))
def test_slerp_endpoints_and_constant_speed(a, b, u):
    a, b = R.normalize(a), R.normalize(b)
    assert R.quat_angle_between(R.slerp(a, b, 0.0), a) < 1e-6
    assert R.quat_angle_between(R.slerp(a, b, 1.0), b) < 1e-6
    total = R.quat_angle_between(a, b)
    mid = R.slerp(a, b, u)
    assert abs(R.quat_angle_between(a, mid) - u * total) < 1e-6
