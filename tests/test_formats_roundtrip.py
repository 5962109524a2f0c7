"""generate -> write -> read -> equal within float tolerance, for every format writer."""

import numpy as np
import pytest

from vista_core.episode import Episode
from vista_core.formats import read_source
from vista_core.rotations import quat_angle_between
from vista_core.synth.generate import SynthConfig, arms_for, synth_episode, write_episodes

# (writer, position/gripper tolerance, timestamp tolerance in ns, image tolerance (mean abs, 0-255))
CASES = [
    ("fastumi_hdf5", 1e-12, 1, 0.0),          # float64, lossless gzip images
    ("fastumi_session", 1e-8, 1, 6.0),        # text with 9 significant digits, h264 video
    ("slam_csv", 1e-8, 1_000, 6.0),          # ORB-SLAM3 writes times with 6 decimals, poses with 9
    ("fastumi_hdf5_hands", 1e-12, 1, 6.0),   # float64 state, JPEG frames, no timestamps (uniform at fps)
    ("lerobot_umi", 2e-7, 3_000, 6.0),       # a UMI community port: axis-angle state, camera{j}_rgb
    ("umi_zarr", 2e-7, 1, 6.0),               # float32 arrays, JPEG-XL images; uniform times
    ("lerobot_v21", 2e-7, 3_000, 6.0),        # float32 state and float32 seconds
    ("lerobot_v30", 2e-7, 3_000, 14.0),      # lerobot encodes at crf 30: lossier on 32 px images
]
CFG = SynthConfig(image_size=32, n_waypoints=2, fps=30.0)


def _read_all(path):
    items = list(read_source(path))
    bad = [i for i in items if not isinstance(i, Episode)]
    assert not bad, bad
    return items


@pytest.mark.parametrize("writer,tol,tol_ns,img_tol", CASES, ids=[c[0] for c in CASES])
def test_round_trip(tmp_path, writer, tol, tol_ns, img_tol):
    n_eps = 2 if writer in ("umi_zarr", "lerobot_v21", "lerobot_v30", "lerobot_umi") else 1
    cfg = SynthConfig(**{**CFG.__dict__, "arms": arms_for(writer, True)})
    originals = [synth_episode(100 + k, cfg) for k in range(n_eps)]
    path = write_episodes(originals, writer, tmp_path, "rt", fps=cfg.fps)
    got = _read_all(path)
    assert len(got) == n_eps
    for orig, ep in zip(originals, got):
        assert ep.arm_names == orig.arm_names
        for name in orig.arm_names:
            a, b = orig.arms[name], ep.arms[name]
            assert b.n_samples == a.n_samples
            np.testing.assert_allclose(b.t_ns - b.t_ns[0], a.t_ns - a.t_ns[0], atol=tol_ns, rtol=0)
            np.testing.assert_allclose(b.position, a.position, atol=tol, rtol=0)
            # orientation: the same rotation (q and -q agree), to float32 precision
            assert np.degrees(quat_angle_between(a.quat_xyzw, b.quat_xyzw)).max() < 1e-3
            if writer == "slam_csv":
                assert b.gripper_width is None  # the SLAM file has no gripper
            else:
                np.testing.assert_allclose(b.gripper_width, a.gripper_width, atol=max(tol, 1e-9), rtol=0)
        assert set(ep.cameras) == set(orig.cameras)
        for key, cam in orig.cameras.items():
            rc = ep.cameras[key]
            n = cam.frames.count()
            assert rc.frames.count() == n
            assert rc.t_ns.shape[0] == n
            idx = [0, n // 2, n - 1]
            diff = np.abs(rc.frames.read(idx).astype(float) - cam.frames.read(idx).astype(float)).mean()
            assert diff <= img_tol, f"{key}: mean abs pixel error {diff:.2f}"
        if writer not in ("slam_csv", "fastumi_hdf5_hands"):  # neither file holds the task text
            assert ep.task == orig.task


def test_hdf5_7d_and_single_arm(tmp_path):
    ep = synth_episode(7, SynthConfig(image_size=16, n_waypoints=1, arms=("right",)))
    from vista_core.formats import fastumi_hdf5

    p = fastumi_hdf5.write(ep, tmp_path / "episode_0.hdf5", qpos_dim=7)
    (got,) = _read_all(p)
    assert got.arm_names == ["right"] and got.metadata["qpos_dim"] == 7
    np.testing.assert_allclose(got.arms["right"].gripper_width, ep.arms["right"].gripper_width)
    p8 = fastumi_hdf5.write(ep, tmp_path / "episode_1.hdf5", qpos_dim=8)
    (got8,) = _read_all(p8)
    assert got8.metadata["qpos_dim"] == 8
    np.testing.assert_allclose(got8.arms["right"].position, ep.arms["right"].position)


def test_hdf5_without_timestamps_takes_the_layouts_rate_and_says_so(tmp_path):
    """FastUMI's converters store no time: robot_*/root files are 20 Hz by the converter's default,
    left_hand/right_hand files FastUMI's native 60 fps; --fps (or an fps attribute) wins."""
    import h5py

    from vista_core.formats import ReadOptions
    from vista_core.precheck import precheck

    p = tmp_path / "episode_0.hdf5"
    with h5py.File(p, "w") as f:
        q = np.zeros((40, 8)); q[:, 6] = 1.0
        f["observations/qpos"] = q
    (ep,) = list(read_source(p))
    assert ep.arms["right"].t_ns[1] == 50_000_000  # 20 Hz
    assert any("20 fps" in n and "--fps" in n for n in precheck(ep).notes)
    (ep,) = list(read_source(p, options=ReadOptions(fps=30.0)))
    assert ep.arms["right"].t_ns[3] == 100_000_000 and not ep.metadata["reader_notes"]


def test_session_any_arm_folder_names_and_units(tmp_path):
    from vista_core.formats import fastumi_session

    ep = synth_episode(8, SynthConfig(image_size=16, n_waypoints=1))
    p = fastumi_session.write(ep, tmp_path / "session_x", folder_names={"left": "left_arm_A", "right": "RightHand"})
    (got,) = _read_all(p)
    assert got.metadata["arm_folders"] == {"left": "left_arm_A", "right": "RightHand"}
    # the clamp file holds millimetres, the episode metres
    text = (p / "left_arm_A/Clamp_Data/clamp_data_tum.txt").read_text().splitlines()[0]  # no header, as recorded
    assert abs(float(text.split()[1]) / 1000 - ep.arms["left"].gripper_width[0]) < 1e-9


def test_frame_timestamp_unit_inference(tmp_path):
    from vista_core.formats.fastumi_session import read_frame_timestamps

    for scale, unit in ((1.0, "s"), (1e3, "ms"), (1e6, "us"), (1e9, "ns")):
        f = tmp_path / f"ts_{unit}.csv"
        f.write_text("frame_index,timestamp\n" + "".join(f"{i},{i / 60 * scale:.6f}\n" for i in range(10)))
        np.testing.assert_allclose(read_frame_timestamps(f), np.round(np.arange(10) / 60 * 1e9), atol=1000)  # 6 decimals in the file


def test_content_hash_is_stable_and_format_independent(tmp_path):
    a = synth_episode(5, CFG)
    b = synth_episode(5, CFG)
    assert a.content_hash() == b.content_hash()
    assert synth_episode(6, CFG).content_hash() != a.content_hash()
    p = write_episodes([a], "fastumi_hdf5", tmp_path, "h", fps=30.0)
    (back,) = _read_all(p)
    assert back.content_hash() == a.content_hash()  # float64 storage is exact


def _zarr_store(path):
    """id of the store the reader's cache holds for ``path`` (None: none), then of the one it reads through."""
    from vista_core.formats import umi_zarr

    def held():
        return next((id(v[0]) for k, v in umi_zarr._OPENED.items.items() if k[0] == str(path.resolve())), None)

    before = held()
    umi_zarr._OPENED.get(path)
    return before, held()


def test_umi_zarr_containers_stay_open_per_process(tmp_path):
    """Reading a UMI zarr keeps the container open for the next read (a zip of many chunks costs
    about a second to open), re-opens it when it changed, and a forked child opens its own: the
    parent's file offset is shared across fork, so reading through it would race."""
    import multiprocessing as mp

    cfg = SynthConfig(image_size=16, n_waypoints=1, arms=("right",))
    path = write_episodes([synth_episode(1, cfg), synth_episode(2, cfg)], "umi_zarr", tmp_path, "d", fps=30.0)
    _, store = _zarr_store(path)
    assert len(list(read_source(path))) == 2 and _zarr_store(path) == (store, store)  # the same open container
    with mp.get_context("fork").Pool(1) as pool:
        inherited, own = pool.apply(_zarr_store, (path,))
    assert inherited == store and own != store
    write_episodes([synth_episode(3, cfg)], "umi_zarr", tmp_path, "d", fps=30.0)  # rewritten
    [ep] = list(read_source(path))
    assert ep.n_samples == synth_episode(3, cfg).n_samples != synth_episode(1, cfg).n_samples  # the new content
