"""Our LeRobot reader against lerobot's own library: both directions, offline."""

import numpy as np
import pytest

from vista_core.formats import read_source
from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes


@pytest.fixture(scope="module")
def v30(tmp_path_factory):
    eps = [synth_episode(40 + k, SynthConfig(image_size=32, n_waypoints=1)) for k in range(3)]
    root = write_episodes(eps, "lerobot_v30", tmp_path_factory.mktemp("lr"), "ds", fps=30.0)
    return eps, root


def test_lerobot_loads_what_we_wrote(v30):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    eps, root = v30
    ds = LeRobotDataset("vista/synthetic", root=root)  # default decoder: torchcodec (needs FFmpeg libs)
    assert ds.num_episodes == 3
    assert ds.num_frames == sum(e.n_samples for e in eps)
    assert ds.fps == 30
    item = ds[eps[0].n_samples + 5]  # episode 1, frame 5
    assert int(item["episode_index"]) == 1 and int(item["frame_index"]) == 5
    state = item["observation.state"].numpy()
    arm_l, arm_r = eps[1].arms["left"], eps[1].arms["right"]
    np.testing.assert_allclose(state[:3], arm_l.position[5], atol=1e-6)
    np.testing.assert_allclose(state[8:11], arm_r.position[5], atol=1e-6)
    img = item["observation.images.left_wrist"]
    assert tuple(img.shape) == (3, 32, 32)
    assert item["task"] == eps[1].task


def test_we_read_what_lerobot_wrote(v30):
    eps, root = v30
    got = list(read_source(root))
    assert [g.episode_id for g in got] == [f"ds#{k:06d}" for k in range(3)]
    for e, g in zip(eps, got):
        assert g.metadata["codebase_version"] == "v3.0" and g.metadata["fps"] == 30.0
        np.testing.assert_allclose(g.arms["right"].quat_xyzw, e.arms["right"].quat_xyzw, atol=1e-6)
        # the episode's window of the shared video file holds exactly its frames
        assert g.cameras["right_wrist"].frames.count() == e.n_samples


def test_eight_dim_state_names_the_arm(tmp_path):
    ep = synth_episode(9, SynthConfig(image_size=16, n_waypoints=1, arms=("left",)))
    root = write_episodes([ep], "lerobot_v21", tmp_path, "single", fps=30.0)
    (got,) = list(read_source(root))
    assert got.arm_names == ["left"]  # from the feature names l_x ... l_gripper
    np.testing.assert_allclose(got.arms["left"].gripper_width, ep.arms["left"].gripper_width, atol=1e-7)
