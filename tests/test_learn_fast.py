"""FAST tokenizer, normalization and delta actions: known answers and round trips."""

from __future__ import annotations

import numpy as np
import pytest

from vista_core.learn.fast import FastTokenizer, MalformedTokens
from vista_core.learn.normalize import QuantileStats, delta_mask_from_names, discretize, pad_to, to_absolute, to_delta


def smooth_chunks(n: int, h: int = 50, d: int = 7, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, h)[None, :, None]
    amp, f = rng.normal(size=(n, 1, d)), rng.uniform(0.2, 1.2, size=(n, 1, d))
    return amp * np.sin(2 * np.pi * f * t + rng.uniform(0, 6, size=(n, 1, d))) + rng.normal(size=(n, 1, d))


@pytest.fixture(scope="module")
def tok() -> FastTokenizer:
    return FastTokenizer.fit(smooth_chunks(400), scale=10.0, vocab_size=1024)


@pytest.mark.parametrize("scale", [10.0, 40.0])
def test_reconstruction_within_the_rounding_bound(scale):
    chunks = smooth_chunks(300)
    t = FastTokenizer.fit(chunks[:250], scale=scale, vocab_size=2048)
    rep = t.report(chunks[250:])
    # orthonormal DCT: per-dim RMS error <= 0.5 / scale (normalized units) when nothing is clipped
    assert rep["clipped_coefficients"] == 0
    assert rep["rms_error_max"] <= 0.5 / scale + 1e-12
    assert rep["rms_bound"] == 0.5 / scale


def test_bpe_compresses_smooth_chunks_versus_binning(tok):
    rep = tok.report(smooth_chunks(60, seed=9))
    assert rep["binning_tokens"] == 350
    assert rep["compression_vs_binning"] > 5.0, rep  # measured about 11.7x


def test_constant_chunk_is_one_dc_coefficient(tok):
    # normalized value z everywhere -> DCT-II (ortho) has only C[0, d] = z * sqrt(H)
    z = 0.3
    chunk = tok.stats.denormalize(np.full((50, 7), z))
    ids = tok.encode(chunk)
    back = tok.stats.normalize(tok.decode(ids))
    expected = np.rint(10.0 * z * np.sqrt(50)) / 10.0 / np.sqrt(50)
    np.testing.assert_allclose(back, expected, atol=1e-12)


def test_save_load_round_trip_is_exact(tok, tmp_path):
    tok.save(tmp_path / "fast")
    again = FastTokenizer.load(tmp_path / "fast")
    assert (again.horizon, again.action_dim, again.scale, again.max_abs) == (tok.horizon, tok.action_dim, tok.scale, tok.max_abs)
    np.testing.assert_array_equal(again.stats.q01, tok.stats.q01)
    np.testing.assert_array_equal(again.stats.q99, tok.stats.q99)
    assert again.bpe.to_str() == tok.bpe.to_str()
    for c in smooth_chunks(20, seed=3):
        ids = tok.encode(c)
        assert again.encode(c) == ids
        np.testing.assert_array_equal(again.decode(ids), tok.decode(ids))


def test_malformed_sequences(tok):
    ids = tok.encode(smooth_chunks(1, seed=5)[0])
    with pytest.raises(MalformedTokens, match="outside the FAST vocabulary"):
        tok.decode(ids + [tok.vocab_size + 3])
    with pytest.raises(MalformedTokens, match="coefficients"):
        tok.decode(ids[:-2])
    # documented fallback: missing (high-frequency) coefficients are zero, the chunk keeps its shape
    short = tok.decode(ids[: max(1, len(ids) // 2)], on_error="pad")
    assert short.shape == (50, 7) and np.all(np.isfinite(short))
    assert tok.decode([], on_error="pad").shape == (50, 7)


def test_token_ids_map_into_the_vocabulary_tail():
    vocab, skip = 257_152, 128
    ids = [0, 1, 1023]
    mapped = FastTokenizer.to_backbone_ids(ids, vocab, skip)
    assert mapped == [vocab - 1 - skip, vocab - 2 - skip, vocab - 1 - skip - 1023]
    assert FastTokenizer.from_backbone_ids(mapped, vocab, skip) == ids


def test_delta_absolute_round_trip():
    rng = np.random.default_rng(0)
    names = ["l_x", "l_y", "l_z", "l_qx", "l_qy", "l_qz", "l_qw", "l_gripper"]
    mask = delta_mask_from_names(names)
    assert mask.tolist() == [True] * 7 + [False]
    # dyadic values: subtraction and addition are exact, so the round trip is bit-exact
    a = rng.integers(-512, 512, size=(3, 10, 8)) / 64.0
    s = rng.integers(-512, 512, size=(3, 8)) / 64.0
    d = to_delta(a, s, mask)
    np.testing.assert_array_equal(d[..., 7], a[..., 7])  # gripper stays absolute
    np.testing.assert_array_equal(d[..., :7], a[..., :7] - s[:, None, :7])
    np.testing.assert_array_equal(to_absolute(d, s, mask), a)
    # arbitrary floats: back within one rounding of the addition
    a, s = rng.normal(size=(4, 50, 8)), rng.normal(size=(4, 8))
    np.testing.assert_allclose(to_absolute(to_delta(a, s, mask), s, mask), a, rtol=0, atol=4e-16 * 8)


def test_quantile_normalization_and_bins():
    x = np.linspace(-3.0, 5.0, 1001)[:, None] * np.array([[1.0, 0.0]]) + np.array([[0.0, 2.0]])
    st = QuantileStats.fit(x)
    np.testing.assert_allclose(st.normalize(np.array([st.q01, st.q99])), [[-1, 0], [1, 0]])
    np.testing.assert_allclose(st.denormalize(st.normalize(x)), x, atol=1e-12)  # constant dim comes back too
    assert discretize(np.array([-1.0, -0.999, 0.0, 0.999, 1.0, 7.0])).tolist() == [0, 0, 128, 255, 255, 255]
    assert pad_to(np.ones((2, 3)), 5).tolist() == [[1, 1, 1, 0, 0]] * 2
    with pytest.raises(ValueError, match="exceeds"):
        pad_to(np.ones(40), 32)
