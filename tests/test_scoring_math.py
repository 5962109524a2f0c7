"""Known-answer tests for the scoring curves, s_tc, S, S_cross and re-scoring (paper §3.3)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vista_core.episode import ArmTrack, Episode, uniform_timestamps_ns
from vista_core.rotations import rotvec_to_quat
from vista_core.scoring.aggregate import RawMeasures, ScoreParams, cross_embodiment, overall, rescore
from vista_core.scoring.continuity import continuity_measures, continuity_score
from vista_core.scoring.curves import CollisionMap, GCurve, rotation_curve, translation_curve


def test_g_regimes_translation_mm():
    g = translation_curve()
    assert g(0.0) == 100.0 and g(5.0) == 100.0
    assert g(25.0) == pytest.approx(80.0)  # 100 - 40 * 20/40
    assert g(45.0) == pytest.approx(60.0)
    assert g(145.0) == pytest.approx(60.0 * np.exp(-1.0))


def test_g_regimes_rotation_deg():
    g = rotation_curve()
    assert g(1.0) == 100.0 and g(5.0) == pytest.approx(80.0) and g(9.0) == pytest.approx(60.0)
    assert g(20.0) == pytest.approx(60.0 * np.exp(-11.0 / 20.0))
    # no jump at 1 deg: the reference code's a/8 bug would give 100 - 40/8 = 95 just above 1 deg
    assert g(1.0 + 1e-9) == pytest.approx(100.0, abs=1e-6)


@given(st.floats(0, 500), st.floats(0, 500))
def test_g_is_non_increasing(a, b):
    g = translation_curve()
    lo, hi = sorted((a, b))
    assert g(lo) >= g(hi) - 1e-12


def test_collision_map():
    c = CollisionMap()
    assert c(0.0) == 0.0 and c(0.005) == 0.0 and c(0.045) == 100.0 and c(1.0) == 100.0
    assert c(0.025) == pytest.approx(50.0)


def _episode(steps_pos_m, steps_rot_deg, fps=30.0):
    n = len(steps_pos_m) + 1
    pos = np.zeros((n, 3))
    pos[1:, 0] = np.cumsum(steps_pos_m)
    ang = np.radians(np.concatenate([[0], np.cumsum(steps_rot_deg)]))
    quat = rotvec_to_quat(np.stack([np.zeros(n), np.zeros(n), ang], 1))
    arm = ArmTrack(t_ns=uniform_timestamps_ns(n, fps), position=pos, quat_xyzw=quat, gripper_width=np.zeros(n))
    return Episode("e", "mem", "synthetic", {"right": arm})


def s_tc_of(ep):
    m = continuity_measures(ep)
    return continuity_score(m.max_step_pos_m, m.max_step_rot_deg), m


def test_s_tc_one_30mm_step_is_75():
    s, m = s_tc_of(_episode([0.001] * 10 + [0.030] + [0.001] * 10, [0.1] * 21))
    assert s == pytest.approx(75.0, abs=1e-6)
    assert m.max_step_pos_m == pytest.approx(0.030) and m.pos_index == 11 and m.pos_arm == "right"
    assert m.sample_hz == pytest.approx(30.0)


def test_s_tc_one_20deg_step():
    s, m = s_tc_of(_episode([0.001] * 21, [0.2] * 10 + [20.0] + [0.2] * 10))
    assert s == pytest.approx(60.0 * np.exp(-11.0 / 20.0), abs=1e-6)
    assert m.max_step_rot_deg == pytest.approx(20.0, abs=1e-9)


def test_s_tc_small_steps_full_marks():
    s, _ = s_tc_of(_episode([0.0049] * 30, [0.99] * 30))
    assert s == pytest.approx(100.0, abs=1e-6)


def test_s_tc_minimum_over_arms():
    a = _episode([0.001] * 20, [0.1] * 20)
    b = _episode([0.001] * 5 + [0.025] + [0.001] * 14, [0.1] * 20)
    ep = Episode("e", "mem", "synthetic", {"left": a.arms["right"], "right": b.arms["right"]})
    s, m = s_tc_of(ep)
    assert s == pytest.approx(80.0) and m.pos_arm == "right"


def test_overall_and_cross():
    assert overall(100, 94.69, 39.35) == pytest.approx(100 * 0.9469 * 0.3935)
    assert overall(80, 50, 25) == pytest.approx(80 * 50 * 25 / 1e4)  # uniform weights: product / 1e4
    assert overall(80, 50, 25, (0.5, 2.0, 0.5)) == pytest.approx(100 * 0.8**0.5 * 0.5**2 * 0.25**0.5)
    assert overall(0.0, 100, 100, (0.0, 1.5, 1.5)) == pytest.approx(100.0)  # weight 0 ignores the score
    assert cross_embodiment({"a": 90.0, "b": 60.0, "c": 30.0}) == pytest.approx(60.0)


def test_weights_must_sum_to_three():
    with pytest.raises(ValueError):
        ScoreParams(weights=(1.0, 1.0, 0.5))
    with pytest.raises(ValueError):
        ScoreParams(weights=(-1.0, 2.0, 2.0))


def test_rescore_from_raw_measures():
    raw = RawMeasures(max_step_pos_m=0.030, max_step_rot_deg=0.5, min_collision_dist_m=0.025,
                      max_track_pos_err_m=0.004, max_track_rot_err_deg=5.0)
    s = rescore(raw)
    assert (s.s_tc, s.s_sr, s.s_ef) == pytest.approx((75.0, 50.0, 80.0))
    assert s.S == pytest.approx(75 * 50 * 80 / 1e4)
    strict = rescore(raw, ScoreParams(weights=(0.5, 2.0, 0.5), collision=CollisionMap(d_col_min=0.01, d_col_max=0.03)))
    assert strict.s_sr == pytest.approx(75.0)
    assert strict.S == pytest.approx(100 * 0.75**0.5 * 0.75**2 * 0.8**0.5)
    g = GCurve(d_min=10, d_max=50, d_scale=100)
    assert rescore(raw, ScoreParams(pos_curve=g)).s_tc == pytest.approx(100 - 40 * 20 / 40)


def test_vectorised_rescore_equals_rowwise():
    from vista_core.scoring.aggregate import rescore_arrays

    rng = np.random.default_rng(0)
    n = 500
    cols = [rng.uniform(0, 0.2, n), rng.uniform(0, 40, n), rng.uniform(-0.01, 0.1, n), rng.uniform(0, 0.3, n), rng.uniform(0, 60, n)]
    p = ScoreParams(weights=(0.5, 2.0, 0.5), collision=CollisionMap(d_col_min=0.01, d_col_max=0.05))
    vec = rescore_arrays(*cols, p)
    for i in range(0, n, 7):
        s = rescore(RawMeasures(*(c[i] for c in cols)), p)
        assert (vec["s_tc"][i], vec["s_sr"][i], vec["s_ef"][i], vec["S"][i]) == pytest.approx((s.s_tc, s.s_sr, s.s_ef, s.S), abs=1e-12)


@given(st.lists(st.one_of(st.integers(-10**12, 10**12), st.floats(-1e12, 1e12, allow_nan=False)), min_size=1, max_size=40))
def test_median_is_numpys(values):
    from vista_core.stats import median

    assert median(values) == float(np.median(np.asarray(values, dtype=np.float64)))


def test_median_edge_cases():
    from vista_core.stats import median

    assert median([3]) == 3.0 and median([4, 1]) == 2.5 and median([5, 1, 3]) == 3.0
    assert median(np.array([33_333_333, 33_333_334, 33_333_333, 33_333_335], dtype=np.int64)) == 33_333_333.5
    assert np.isnan(median([])) and np.isnan(median([1.0, float("nan"), 2.0]))


def test_continuity_and_precheck_do_not_load_numpy_masked_arrays(tmp_path):
    """np.median loads numpy.ma on its first call (~10 ms of every short `vista score`): reading
    an episode, its pre-check and its continuity measures take their medians without it. In a fresh
    interpreter, on a file written here."""
    import subprocess
    import sys

    from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

    write_episodes([synth_episode(3, SynthConfig(image_size=16, n_waypoints=1))], "umi_zarr", tmp_path / "raw", "one", fps=30.0)
    code = ("import sys\n"
            "from vista_core.formats.refs import list_refs, load_refs\n"
            "from vista_core.precheck import precheck\n"
            "from vista_core.scoring.continuity import continuity_measures\n"
            f"(_, ep), = list(load_refs(list_refs({str(tmp_path / 'raw')!r})))\n"
            "pre = precheck(ep)\n"
            "m = continuity_measures(ep)\n"
            "assert pre.passed and abs(m.sample_hz - 30.0) < 1e-3, (pre.reasons, m)\n"
            "print('numpy.ma' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "False"
