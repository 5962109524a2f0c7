"""Readers stream: episodes come one at a time and frames are decoded only when asked."""

import tracemalloc


from vista_core.formats import read_source
from vista_core.precheck import PrecheckConfig, precheck
from vista_core.synth.generate import SynthConfig, synth_episode, write_episodes


class CountingFrames:
    def __init__(self, base):
        self.base, self.reads = base, 0

    def count(self):
        return self.base.count()

    def read(self, idx):
        self.reads += len(list(idx))
        return self.base.read(idx)

    def describe(self):
        return "counting"


def test_zarr_iteration_holds_one_episode_not_the_images(tmp_path):
    cfg = SynthConfig(image_size=128, n_waypoints=2)
    eps = [synth_episode(60 + k, cfg) for k in range(4)]
    path = write_episodes(eps, "umi_zarr", tmp_path, "big", fps=30.0)
    pixels = sum(e.n_samples for e in eps) * 2 * 128 * 128 * 3  # raw image bytes in the file
    tracemalloc.start()
    n = 0
    for item in read_source(path):
        r = precheck(item, PrecheckConfig(decode_check="none"))
        assert r.passed, r.details
        n += 1
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert n == 4
    assert peak < pixels / 10, f"peak {peak / 1e6:.1f} MB vs {pixels / 1e6:.1f} MB of images"


def test_read_source_is_lazy(tmp_path):
    for k in range(3):
        write_episodes([synth_episode(k, SynthConfig(image_size=16, n_waypoints=1))], "fastumi_hdf5", tmp_path, f"episode_{k}", fps=30.0)
    it = read_source(tmp_path)
    first = next(it)  # later files are not opened yet
    assert first.episode_id == "episode_0.hdf5"
    (tmp_path / "episode_2.hdf5").write_bytes(b"gone bad after the walk started")
    rest = [precheck(i).reasons for i in it]
    assert rest == [[], ["unreadable_file"]]


def test_precheck_decodes_only_probe_frames():
    ep = synth_episode(3, SynthConfig(image_size=16, n_waypoints=1))
    counters = {}
    for key, cam in ep.cameras.items():
        cam.frames = counters[key] = CountingFrames(cam.frames)
    ep.format = "fastumi_hdf5"
    assert precheck(ep).passed
    assert all(c.reads == 2 for c in counters.values())  # first and last frame only
