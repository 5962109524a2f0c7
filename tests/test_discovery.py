"""Format detection and recursive discovery."""


import pytest

from vista_core.formats import detect_format, discover
from vista_core.formats import UnknownFormatError
from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes

CFG = SynthConfig(image_size=8, n_waypoints=1)


def test_detects_each_format_and_does_not_descend(tmp_path):
    ep = synth_episode(1, CFG)
    one = synth_episode(2, SynthConfig(image_size=8, n_waypoints=1, arms=("right",)))
    paths = {
        "fastumi_hdf5": write_episodes([ep], "fastumi_hdf5", tmp_path / "a" / "deep", "episode_0", fps=30),
        "fastumi_session": write_episodes([ep], "fastumi_session", tmp_path / "b", "s1", fps=30),
        "slam_csv": write_episodes([one], "slam_csv", tmp_path / "c", "demo_0", fps=30),
        "umi_zarr": write_episodes([ep], "umi_zarr", tmp_path / "d", "ds", fps=30),
        "lerobot": write_episodes([ep], "lerobot_v21", tmp_path / "e", "lr", fps=30),
    }
    for fmt, p in paths.items():
        assert detect_format(p) == fmt
    found = list(discover(tmp_path))
    assert sorted(f for _, f in found) == sorted(paths)
    assert {p for p, _ in found} == set(paths.values())  # nothing inside a dataset/session is listed twice
    assert list(discover(tmp_path, "umi_zarr")) == [(paths["umi_zarr"], "umi_zarr")]
    assert detect_format(tmp_path) is None


def test_unknown_format_name(tmp_path):
    with pytest.raises(UnknownFormatError):
        list(discover(tmp_path, "nope"))
