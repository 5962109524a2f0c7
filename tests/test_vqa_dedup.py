"""Near-duplicate frame removal: exact and perturbed copies go, different frames stay, the sharpest survives."""

from __future__ import annotations

import cv2
import numpy as np

from vista_core.synth.generate import SynthConfig, synth_episode
from vista_core.vqa.dedup import dedup_frames, hamming, phash
from vista_core.vqa.sampling import SampledFrame, choose_indices, sample_frames


def _frame(img, i, ep="e", view="left_wrist"):
    return SampledFrame(ep, view, i, i * 1000, img)


def _scene(seed):
    return synth_episode(seed, SynthConfig(image_size=96)).cameras["left_wrist"].frames.read([0])[0]


def test_exact_and_perturbed_copies_removed_different_frames_kept():
    a, b = _scene(1), _scene(2)
    rng = np.random.default_rng(0)
    noisy = np.clip(a.astype(int) + rng.integers(-6, 7, a.shape), 0, 255).astype(np.uint8)
    brighter = np.clip(a.astype(int) + 10, 0, 255).astype(np.uint8)
    frames = [_frame(a, 0), _frame(a.copy(), 1), _frame(noisy, 2), _frame(b, 5), _frame(brighter, 9)]
    rep = dedup_frames(frames, max_hamming=8)
    kept_idx = sorted(f.frame_index for f in rep.kept)
    assert 5 in kept_idx and len(kept_idx) == 2  # one of the a-copies + the different scene b
    reasons = {f.frame_index: r for f, r, _ in rep.removed}
    assert len(reasons) == 3
    assert set(reasons.values()) <= {"exact", "adjacent", "same_episode"}
    assert rep.counts()["exact"] + rep.counts()["adjacent"] + rep.counts()["same_episode"] == 3
    assert hamming(phash(a), phash(b)) > 8


def test_sharpest_frame_of_a_group_is_kept_and_reasons():
    a = _scene(3)
    blurred = cv2.GaussianBlur(a, (3, 3), 0.8)
    frames = [_frame(blurred, 0), _frame(a, 1), _frame(a.copy(), 7)]
    rep = dedup_frames(frames, max_hamming=10)
    assert [f.frame_index for f in rep.kept] == [1]
    reasons = {f.frame_index: r for f, r, _ in rep.removed}
    assert reasons == {0: "adjacent", 7: "exact"}


def test_frames_of_different_episodes_are_never_merged():
    a = _scene(4)
    rep = dedup_frames([_frame(a, 0, ep="x"), _frame(a.copy(), 0, ep="y")])
    assert len(rep.kept) == 2 and not rep.removed


def test_threshold_zero_keeps_perturbed_frames():
    a = _scene(5)
    b = a.copy()
    b[40:60, 40:60] = 255 - b[40:60, 40:60]  # a visible local change
    assert hamming(phash(a), phash(b)) > 0
    rep = dedup_frames([_frame(a, 0), _frame(b, 1)], max_hamming=0)
    assert len(rep.kept) == 2


def test_sampling_is_seeded_and_covers_both_views():
    ep = synth_episode(7, SynthConfig(image_size=48))
    f1 = sample_frames(ep, 3, seed=0)
    f2 = sample_frames(ep, 3, seed=0)
    assert [(f.view, f.frame_index) for f in f1] == [(f.view, f.frame_index) for f in f2]
    assert {f.view for f in f1} == {"left_wrist", "right_wrist"} and len(f1) == 6
    assert all(np.array_equal(x.image, y.image) for x, y in zip(f1, f2))
    assert [f.frame_index for f in sample_frames(ep, 3, seed=1)] != [f.frame_index for f in f1]
    assert choose_indices(2, 5, 0, "k") == [0, 1]
    assert choose_indices(0, 5, 0, "k") == []
