"""Conformance: files laid out exactly as the upstream tools write them, built here by independent
code (or the upstream writer library itself) -- never by our own writers -- and read by our readers.

Each fixture's docstring names where its layout facts come from. The content is an analytic
motion (a circle with a yaw sweep), so what must come back is known exactly.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from vista_core.episode import Episode
from vista_core.formats import ReadOptions, read_source
from vista_core.precheck import precheck
from vista_core.rotations import quat_angle_between, quat_to_rotvec
from vista_core.scoring.continuity import continuity_measures


def motion(n: int, fps: float, phase: float = 0.0):
    """Circle of radius 5 cm in x/y, 2 cm in z, yaw sweep of 40 deg: (t s, pos m, quat xyzw)."""
    t = np.arange(n) / fps
    a = 2 * np.pi * t / max(t[-1], 1e-9) + phase
    pos = np.stack([0.05 * np.cos(a), 0.05 * np.sin(a), 0.02 * np.sin(2 * a)], axis=1) + [0.3, 0.0, 0.2]
    yaw = np.radians(40) * np.sin(a) / 2
    quat = np.stack([np.zeros(n), np.zeros(n), np.sin(yaw), np.cos(yaw)], axis=1)
    return t, pos, quat


def frames(n: int, size: int = 32, seed: int = 0) -> np.ndarray:
    """RGB frames with a moving bright square, distinct per frame."""
    out = np.full((n, size, size, 3), 40, np.uint8)
    for k in range(n):
        x = 2 + (k * 3) % (size - 10)
        out[k, 4:12, x:x + 8] = (220, 60 + seed * 40, 30)
    return out


def one(path, **opts):
    items = list(read_source(path, options=ReadOptions(**opts)))
    assert len(items) == 1, items
    assert isinstance(items[0], Episode), items[0]
    return items[0]


# --------------------------------------------------------------------------- ORB-SLAM3 csv


def orbslam3_csv(path, t, pos, quat, *, lead_in=0, recently_lost=(), lost=(), flip_every_other=False, fps=60.0):
    """``camera_trajectory.csv`` as UMI's ORB-SLAM3 fork writes it.

    Layout facts (cheng-chi/ORB_SLAM3, src/System.cc ``System::SaveTrajectoryCSV``, src/Tracking.cc,
    Examples/Monocular-Inertial/gopro_slam.cc): header
    ``frame_idx,timestamp,state,is_lost,is_keyframe,x,y,z,q_x,q_y,q_z,q_w``; the stream in ``fixed``
    notation, timestamp ``setprecision(6)``, pose ``setprecision(9)``; booleans the literal words
    ``true``/``false`` (no boolalpha); one row per video frame fed to Track(), ``frame_idx`` from 0,
    tracked rows timed ``frame_idx / fps``; ``is_lost = !(state == OK || state == RECENTLY_LOST)``; a
    lost row is ``true,false,0,0,0,0,0,0,0`` and repeats the previous row's timestamp; before
    initialisation the state is NOT_INITIALIZED (1). SPEC §2 example rows; q and -q both occur.
    """
    n = len(t)
    rows = ["frame_idx,timestamp,state,is_lost,is_keyframe,x,y,z,q_x,q_y,q_z,q_w"]
    last = 0.0
    for i in range(lead_in):
        rows.append(f"{i},{last:.6f},1,true,false,0,0,0,0,0,0,0")
    for k in range(n):
        idx = lead_in + k
        if k in lost:
            rows.append(f"{idx},{last:.6f},4,true,false,0,0,0,0,0,0,0")
            continue
        last = idx / fps
        q = -quat[k] if flip_every_other and k % 2 else quat[k]
        state = 3 if k in recently_lost else 2
        kf = "true" if k % 15 == 0 and state == 2 else "false"
        rows.append(f"{idx},{last:.6f},{state},false,{kf}," + ",".join(f"{v:.9f}" for v in (*pos[k], *q)))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")
    return path


def test_orbslam3_csv_real_layout(tmp_path):
    """Booleans as words, a state-1 lead-in, a RECENTLY_LOST run, LOST rows with repeated times,
    sign-flipped quaternions: read, lead-in trimmed and reported, lost run flagged, lost rows'
    times restored, and the same continuity as the sign-consistent file."""
    t, pos, quat = motion(240, 60.0)
    real = orbslam3_csv(tmp_path / "a/demos/demo_C3464_2024.10.30/camera_trajectory.csv", t, pos, quat, lead_in=12,
                        recently_lost=range(100, 103), lost=range(103, 105), flip_every_other=True)
    clean = orbslam3_csv(tmp_path / "b/demos/demo_C3464_2024.10.30/camera_trajectory.csv", t, pos, quat, lead_in=12,
                         recently_lost=range(100, 103), lost=range(103, 105))
    from vista_core.video import write_video

    for p in (real, clean):
        write_video(p.parent / "raw_video.mp4", frames(12 + 240), 60)  # one frame per csv row
    ep, ref = one(real), one(clean)
    arm = ep.arms["right"]
    np.testing.assert_array_equal(ep.cameras["right_wrist"].frames.read([0])[0] > 128,
                                  frames(252)[12] > 128)  # frame 0 of the episode is video frame 12
    assert arm.n_samples == 240 and ep.metadata["slam_lead_in_frames"] == 12
    assert np.flatnonzero(~arm.tracking_ok).tolist() == [100, 101, 102, 103, 104]
    # LOST rows carried the previous time; restored to frame_idx / 60
    np.testing.assert_allclose(arm.t_ns / 1e9, (12 + np.arange(240)) / 60.0, atol=1e-6)
    r = precheck(ep)
    assert r.passed, r.details  # a 5-frame (83 ms) loss is under the 0.10 s / 5 % gates
    assert any("lead-in" in n and "12 frame" in n for n in r.notes) and any("restored" in n for n in r.notes)
    a, b = continuity_measures(ep), continuity_measures(ref)
    assert a.max_step_pos_m == pytest.approx(b.max_step_pos_m, abs=1e-12)
    assert a.max_step_rot_deg == pytest.approx(b.max_step_rot_deg, abs=1e-9)
    assert a.max_step_rot_deg < 10.0  # the bridged 6-frame step, not a 180-degree "jump" from a sign flip


def test_orbslam3_boolean_spellings_and_empty_files(tmp_path):
    t, pos, quat = motion(90, 60.0)
    p = orbslam3_csv(tmp_path / "d1/camera_trajectory.csv", t, pos, quat)
    p.write_text(p.read_text().replace(",false,", ",0,").replace(",true,", ",1,"))  # 0/1 accepted too
    assert one(p).arms["right"].n_samples == 90
    empty = tmp_path / "d2/camera_trajectory.csv"
    empty.parent.mkdir()
    empty.write_bytes(b"")
    (fail,) = read_source(empty)
    assert precheck(fail).reasons == ["unreadable_file"] and "empty file" in fail.detail
    header = tmp_path / "d3/camera_trajectory.csv"
    header.parent.mkdir()
    header.write_text("frame_idx,timestamp,state,is_lost,is_keyframe,x,y,z,q_x,q_y,q_z,q_w\n")
    (fail,) = read_source(header)
    assert fail.code == "missing_stream" and "header only" in fail.detail
    bad = tmp_path / "d4/camera_trajectory.csv"
    bad.parent.mkdir()
    bad.write_text(p.read_text().replace(",0,", ",maybe,", 1))
    (fail,) = read_source(bad)
    assert fail.code == "unreadable_file" and "maybe" in fail.detail


def test_umi_demo_folder_without_slam_output_is_a_failed_episode(tmp_path):
    """UMI's session layout (universal_manipulation_interface, scripts_slam_pipeline/00_process_videos.py
    and 06_generate_dataset_plan.py): ``demos/demo_<serial>_<date>/raw_video.mp4`` + ``imu_data.json``;
    ``camera_trajectory.csv`` only where SLAM localised the demo ("Ignored ..., no camera_trajectory.csv")."""
    from vista_core.video import write_video

    t, pos, quat = motion(90, 60.0)
    good = orbslam3_csv(tmp_path / "demos/demo_C1_2024.01.01_10.00.00.000000/camera_trajectory.csv", t, pos, quat)
    write_video(good.parent / "raw_video.mp4", frames(90), 60)
    lost = tmp_path / "demos/demo_C1_2024.01.01_10.05.00.000000"
    lost.mkdir(parents=True)
    write_video(lost / "raw_video.mp4", frames(30), 60)
    (lost / "imu_data.json").write_text("{}")
    items = {i.episode_id: i for i in read_source(tmp_path)}
    assert set(items) == {"demos/demo_C1_2024.01.01_10.00.00.000000/camera_trajectory.csv",
                          "demos/demo_C1_2024.01.01_10.05.00.000000"}
    fail = items["demos/demo_C1_2024.01.01_10.05.00.000000"]
    assert precheck(fail).reasons == ["missing_stream"] and "SLAM did not localise" in fail.detail
    assert precheck(items["demos/demo_C1_2024.01.01_10.00.00.000000/camera_trajectory.csv"]).passed


# --------------------------------------------------------------------------- UMI zarr


def test_umi_replay_buffer_zarr(tmp_path):
    """A ReplayBuffer as UMI's pipeline writes it (real-stanford/universal_manipulation_interface,
    scripts_slam_pipeline/07_generate_replay_buffer.py; diffusion_policy/common/replay_buffer.py):
    a zarr v2 ZipStore, ``meta/episode_ends`` int64 cumulative ends, ``data/robot{i}_eef_pos`` (N,3),
    ``robot{i}_eef_rot_axis_angle`` (N,3), ``robot{i}_gripper_width`` (N,1), ``robot{i}_demo_start_pose``
    / ``demo_end_pose`` (N,6), all float32; ``data/camera{j}_rgb`` (N,H,W,3) uint8 in JPEG-XL chunks of
    one frame (imagecodecs' numcodecs ``JpegXl``); no per-frame time, no fps and no task attributes
    (59.94 Hz GoPro footage). robot0 is the right gripper."""
    import zarr
    from imagecodecs.numcodecs import Jpegxl, register_codecs

    register_codecs()
    n1, n2 = 120, 90
    eps = [motion(n1, 59.94), motion(n2, 59.94, phase=1.0)]
    pos = np.concatenate([e[1] for e in eps]).astype(np.float32)
    rot = np.concatenate([quat_to_rotvec(e[2]) for e in eps]).astype(np.float32)
    grip = np.full((n1 + n2, 1), 0.05, np.float32)
    img = frames(n1 + n2)
    store = zarr.ZipStore(str(tmp_path / "dataset.zarr.zip"), mode="w")
    root = zarr.group(store=store)
    root.require_group("meta").array("episode_ends", np.array([n1, n1 + n2], np.int64))
    data = root.require_group("data")
    data.array("robot0_eef_pos", pos, chunks=(64, 3))
    data.array("robot0_eef_rot_axis_angle", rot, chunks=(64, 3))
    data.array("robot0_gripper_width", grip, chunks=(64, 1))
    data.array("robot0_demo_start_pose", np.zeros((n1 + n2, 6), np.float32))
    data.array("robot0_demo_end_pose", np.zeros((n1 + n2, 6), np.float32))
    data.array("camera0_rgb", img, chunks=(1, *img.shape[1:]), compressor=Jpegxl(level=99))
    store.close()
    got = list(read_source(tmp_path / "dataset.zarr.zip"))
    assert [g.episode_id for g in got] == ["dataset.zarr.zip#0000", "dataset.zarr.zip#0001"]
    first = got[0]
    assert first.arm_names == ["right"] and first.arms["right"].t_ns[1] == round(1e9 / 59.94)
    np.testing.assert_allclose(first.arms["right"].position, eps[0][1], atol=1e-6)
    assert np.degrees(quat_angle_between(first.arms["right"].quat_xyzw, eps[0][2])).max() < 1e-3
    assert np.abs(first.cameras["right_wrist"].frames.read([5]).astype(int) - img[5]).mean() < 3
    assert all(precheck(g).passed for g in got), [precheck(g).details for g in got]


# --------------------------------------------------------------------------- FastUMI HDF5


def test_fastumi_official_converter_robot_groups(tmp_path):
    """FastUMIData/FastUMI_Data_Conversion raw_hdf5/raw2hdf5.py: dual arm as ``robot_0/`` (left) and
    ``robot_1/`` (right), each ``observations/qpos`` (T,8) float32 ``[x,y,z,qx,qy,qz,qw,clamp]``,
    ``action`` == qpos, ``observations/images/front`` (T,H,W,3) uint8 BGR (raw cv2 frames), gzip 4;
    ``episode_{idx:06d}.hdf5``; 20 Hz by default (``--frequency``), no timestamps, no attributes."""
    import h5py

    n = 60
    p = tmp_path / "episode_000000.hdf5"
    with h5py.File(p, "w") as f:
        for g, phase in (("robot_0", 0.0), ("robot_1", 2.0)):
            _, pos, quat = motion(n, 20.0, phase)
            qpos = np.concatenate([pos, quat, np.full((n, 1), 0.04)], axis=1).astype(np.float32)
            f.create_dataset(f"{g}/observations/qpos", data=qpos)
            f.create_dataset(f"{g}/action", data=qpos)
            f.create_dataset(f"{g}/observations/images/front", data=frames(n)[..., ::-1], compression="gzip", compression_opts=4)
    ep = one(p)
    assert ep.arm_names == ["left", "right"] and ep.arms["left"].t_ns[1] == 50_000_000
    np.testing.assert_allclose(ep.arms["right"].position, motion(n, 20.0, 2.0)[1], atol=1e-6)
    np.testing.assert_array_equal(ep.cameras["left_wrist"].frames.read([3])[0], frames(n)[3])  # BGR -> RGB
    r = precheck(ep)
    assert r.passed, r.details
    assert any("20 fps" in note for note in r.notes)


def test_fastumi_double_arm_hands_layout(tmp_path):
    """The double-arm layout of public converters of real FastUMI data (Loki-Lu/openpi,
    umidata_process/raw2hdf5.py; SPEC §2): ``left_hand/`` and ``right_hand/``, each
    ``observations/state`` (T,8) float64 ``[x,y,z,qx,qy,qz,qw,clamp]``, ``action`` = the next state,
    ``observations/images/wrist`` either dense (T,H,W,3) uint8 converted to RGB with gzip 4, or one
    JPEG per frame as variable-length uint8 (read by that repo's 4_hdf52lerobot.py with imdecode);
    60 fps, no timestamps, no attributes. Today's failure was ``missing_stream: no /observations/qpos``."""
    import h5py

    n = 90
    for variant in ("dense", "jpeg"):
        p = tmp_path / f"{variant}.hdf5"
        with h5py.File(p, "w") as f:
            for g, phase in (("left_hand", 0.0), ("right_hand", 2.0)):
                _, pos, quat = motion(n, 60.0, phase)
                state = np.concatenate([pos, quat, np.full((n, 1), 0.03)], axis=1)
                f.create_dataset(f"{g}/observations/state", data=state)
                f.create_dataset(f"{g}/action", data=np.vstack([state[1:], state[-1:]]))
                img = frames(n, seed=1 if g == "left_hand" else 2)
                if variant == "dense":
                    f.create_dataset(f"{g}/observations/images/wrist", data=img, compression="gzip", compression_opts=4)
                else:
                    ds = f.create_dataset(f"{g}/observations/images/wrist", (n,), dtype=h5py.vlen_dtype(np.uint8))
                    for i in range(n):
                        ds[i] = cv2.imencode(".jpg", img[i][..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])[1].reshape(-1)
        ep = one(p)
        assert ep.arm_names == ["left", "right"] and ep.metadata["layout"] == "hand_groups"
        assert ep.arms["right"].t_ns[60] == 1_000_000_000  # 60 fps
        np.testing.assert_allclose(ep.arms["left"].gripper_width, 0.03)
        got = ep.cameras["right_wrist"].frames.read([7])[0].astype(int)
        assert np.abs(got - frames(n, seed=2)[7]).mean() < 4, variant  # RGB either way
        assert precheck(ep).passed, precheck(ep).details


def test_fastumi_original_single_arm(tmp_path):
    """The original single-arm FastUMI recorder (FastUMI_Data data_collection.py): root
    ``observations/qpos`` (T,7) T265 ``[x,y,z,qx,qy,qz,qw]``, ``action`` == qpos,
    ``observations/images/front`` BGR, ``attrs['sim'] = False``, 20 Hz (60 fps video, every third)."""
    import h5py

    n = 40
    _, pos, quat = motion(n, 20.0)
    p = tmp_path / "episode_0.hdf5"
    with h5py.File(p, "w") as f:
        f.attrs["sim"] = False
        qpos = np.concatenate([pos, quat], axis=1)
        f["observations/qpos"] = qpos
        f["action"] = qpos
        f.create_dataset("observations/images/front", data=frames(n)[..., ::-1], compression="gzip", compression_opts=4)
    ep = one(p)
    assert ep.arm_names == ["right"] and ep.arms["right"].gripper_width is None and ep.metadata["qpos_dim"] == 7
    assert precheck(ep).reasons == ["missing_stream"]  # pose-only 7-D: no gripper yet (added by the TCP step)


# --------------------------------------------------------------------------- FastUMI Pro sessions


def test_fastumi_pro_session_folder(tmp_path):
    """A FastUMI Pro raw session as the recorder writes it (FastUMIData/FastUMI_Data_Conversion readme
    and raw2hdf5.py reader; the recorder's SingleDeviceRecorder/MultiDeviceRecorder): ``session_<date>/``
    with ``left_hand_<serial>/`` and ``right_hand_<serial>/``; ``Merged_Trajectory/merged_trajectory.txt``
    TUM without a header, ``f"{ts:.9f} {x} {y} {z} {qx} {qy} {qz} {qw}"`` (Python float repr);
    ``Clamp_Data/clamp_data_tum.txt`` ``f"{ts:.9f} {value}"``; ``RGB_Images/video.mp4`` at a constant
    60 fps and ``RGB_Images/timestamps.csv`` ``frame_index,seq,header_stamp,aligned_stamp`` (ROS seconds,
    9 decimals; the converter uses ``aligned_stamp``). Clamp unit: mm (our reading; not confirmed)."""
    from vista_core.video import write_video

    n, t0 = 120, 1754032001.25
    root = tmp_path / "session_20250801_102000"
    for arm, phase in (("left_hand_250801DR48FP25002269", 0.0), ("right_hand_250801DR48FP25002270", 1.5)):
        t, pos, quat = motion(n, 60.0, phase)
        d = root / arm
        (d / "Merged_Trajectory").mkdir(parents=True)
        (d / "Merged_Trajectory/merged_trajectory.txt").write_text(
            "".join(f"{t0 + ti:.9f} {p[0]} {p[1]} {p[2]} {q[0]} {q[1]} {q[2]} {q[3]}\n" for ti, p, q in zip(t, pos, quat)))
        (d / "Clamp_Data").mkdir()
        (d / "Clamp_Data/clamp_data_tum.txt").write_text("".join(f"{t0 + k / 30:.9f} {40 + k % 7}\n" for k in range(n // 2)))
        (d / "RGB_Images").mkdir()
        write_video(d / "RGB_Images/video.mp4", frames(n), 60)
        (d / "RGB_Images/timestamps.csv").write_text("frame_index,seq,header_stamp,aligned_stamp\n" + "".join(
            f"{k},{k + 17},{t0 + k / 60 - 0.004:.9f},{t0 + k / 60:.9f}\n" for k in range(n)))
    ep = one(root)
    assert ep.metadata["arm_folders"] == {"left": "left_hand_250801DR48FP25002269", "right": "right_hand_250801DR48FP25002270"}
    np.testing.assert_allclose(ep.cameras["left_wrist"].t_ns, ep.arms["left"].t_ns, atol=1000)  # aligned_stamp
    assert ep.arms["right"].gripper_width[0] == pytest.approx(0.040)
    assert precheck(ep).passed, precheck(ep).details


# --------------------------------------------------------------------------- LeRobot


def test_lerobot_v30_umi_port_through_lerobot(tmp_path):
    """A LeRobot v3.0 dataset of UMI data written by lerobot's own ``LeRobotDataset`` API, with the
    features community converters use (34328/umi2lerobot src/umi/umi_to_lerobot.py, utils/constants.py):
    ``observation.state`` / ``action`` 7-D float32 named ``x,y,z,rx,ry,rz,gripper`` (robot0_eef_pos,
    robot0_eef_rot_axis_angle, robot0_gripper_width), camera ``observation.images.camera0_rgb``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    n, fps = 45, 15
    feats = {"observation.state": {"dtype": "float32", "shape": (7,), "names": ["x", "y", "z", "rx", "ry", "rz", "gripper"]},
             "action": {"dtype": "float32", "shape": (7,), "names": ["x", "y", "z", "rx", "ry", "rz", "gripper"]},
             "observation.images.camera0_rgb": {"dtype": "video", "shape": (32, 32, 3), "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create(repo_id="umi/port", fps=fps, features=feats, root=tmp_path / "port", use_videos=True)
    _, pos, quat = motion(n, fps)
    state = np.concatenate([pos, quat_to_rotvec(quat), np.full((n, 1), 0.06)], axis=1).astype(np.float32)
    img = frames(n)
    for i in range(n):
        ds.add_frame({"observation.state": state[i], "action": state[i], "observation.images.camera0_rgb": img[i], "task": "cup"})
    ds.save_episode()
    ds.finalize()
    ep = one(tmp_path / "port")
    assert ep.arm_names == ["right"] and ep.metadata["state_layout"] == "names" and set(ep.cameras) == {"right_wrist"}
    np.testing.assert_allclose(ep.arms["right"].position, pos, atol=1e-6)
    assert np.degrees(quat_angle_between(ep.arms["right"].quat_xyzw, quat)).max() < 1e-3
    assert ep.task == "cup" and precheck(ep).passed, precheck(ep).details


def _v21_dataset(root, names, dim, image_key, fps, n=None, arms=1):
    """LeRobot codebase v2.1 on disk (huggingface/lerobot v2.1 docs: meta/info.json with
    data_path/video_path templates, meta/episodes.jsonl, meta/tasks.jsonl, one parquet per episode
    under data/chunk-000/) -- written field by field, as lerobot no longer writes v2.1 since 0.4."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from vista_core.video import write_video

    n = n or int(1.5 * fps)
    blocks = []
    for a in range(arms):
        _, pos, quat = motion(n, fps, phase=a)
        blocks.append(np.concatenate([pos, quat_to_rotvec(quat), np.full((n, 1), 0.05)], axis=1))
    state = np.concatenate(blocks, axis=1).astype(np.float32)
    feats = {"observation.state": {"dtype": "float32", "shape": [dim], "names": names},
             image_key: {"dtype": "video", "shape": [32, 32, 3], "names": ["height", "width", "channel"]},
             "timestamp": {"dtype": "float32", "shape": [1], "names": None},
             "episode_index": {"dtype": "int64", "shape": [1], "names": None}}
    (root / "meta").mkdir(parents=True)
    (root / "meta/info.json").write_text(json.dumps({
        "codebase_version": "v2.1", "fps": fps, "chunks_size": 1000, "features": feats, "total_episodes": 1,
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"}))
    (root / "meta/episodes.jsonl").write_text(json.dumps({"episode_index": 0, "tasks": ["cup"], "length": n}) + "\n")
    (root / "meta/tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "cup"}) + "\n")
    (root / "data/chunk-000").mkdir(parents=True)
    pq.write_table(pa.table({"observation.state": pa.array(list(state), pa.list_(pa.float32())),
                             "timestamp": pa.array(np.arange(n, dtype=np.float32) / fps),
                             "episode_index": pa.array(np.zeros(n, np.int64))}), root / "data/chunk-000/episode_000000.parquet")
    write_video(root / f"videos/chunk-000/{image_key}/episode_000000.mp4", frames(n), fps)
    return state


def test_lerobot_v21_umi_ports_by_names_and_width(tmp_path):
    """umi2lerobot (v2.1, 60 fps default): single gripper names nested as a list in a list
    ``[["x","y","z","rx","ry","rz","gripper"]]``; two grippers 14-D ``robot0_x..robot0_gripper,
    robot1_x..`` (robot0 = right); lerobot/umi_cup_in_the_wild (v2.0, 10 fps): 7-D named
    ``motor_0..motor_6`` (generic: the width decides), camera ``observation.image``."""
    _v21_dataset(tmp_path / "single", [["x", "y", "z", "rx", "ry", "rz", "gripper"]], 7, "observation.images.camera0_rgb", 60)
    ep = one(tmp_path / "single")
    assert ep.arm_names == ["right"] and set(ep.cameras) == {"right_wrist"} and precheck(ep).passed
    names14 = [f"robot{r}_{c}" for r in (0, 1) for c in ("x", "y", "z", "rx", "ry", "rz", "gripper")]
    state = _v21_dataset(tmp_path / "dual", names14, 14, "observation.images.camera1_rgb", 60, arms=2)
    ep = one(tmp_path / "dual")
    assert ep.arm_names == ["left", "right"]
    np.testing.assert_allclose(ep.arms["right"].position, state[:, :3], atol=1e-6)  # robot0 first = right
    np.testing.assert_allclose(ep.arms["left"].position, state[:, 7:10], atol=1e-6)
    assert set(ep.cameras) == {"left_wrist"}  # camera1 is robot1's wrist
    _v21_dataset(tmp_path / "cup", [f"motor_{i}" for i in range(7)], 7, "observation.image", 10)
    ep = one(tmp_path / "cup")
    assert ep.metadata["state_layout"] == "rotvec7" and set(ep.cameras) == {"right_wrist"}
    assert abs(ep.arms["right"].t_ns[1] - 100_000_000) <= 1_000  # float32 seconds


def test_lerobot_unknown_layout_is_a_reason_not_a_misreading(tmp_path):
    _v21_dataset(tmp_path / "joints", [f"joint_{c}" for c in "abcdefg"], 7, "observation.images.camera0_rgb", 30)
    (fail,) = read_source(tmp_path / "joints")
    assert fail.code == "unreadable_file" and "no pose component" in fail.detail
    items = list(read_source(tmp_path / "joints", options=ReadOptions(state_layout="rotvec7")))  # the user says
    assert isinstance(items[0], Episode)
    _v21_dataset(tmp_path / "odd", None, 7, "observation.images.camera0_rgb", 30)
    info = json.loads((tmp_path / "odd/meta/info.json").read_text())
    info["features"]["observation.state"]["shape"] = [9]
    (tmp_path / "odd/meta/info.json").write_text(json.dumps(info))
    (fail,) = read_source(tmp_path / "odd")
    assert fail.code == "unreadable_file" and "9-D" in fail.detail and "--state-layout" in fail.detail
