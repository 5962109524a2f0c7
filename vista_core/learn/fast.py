"""FAST action tokenizer: quantile normalization, per-dimension DCT, scale and round, BPE.

An action chunk ``a`` (H steps x D dims, model units: delta pose + absolute gripper) becomes

1. ``z = normalize(a)``, quantile statistics fitted on the training chunks (see
   :class:`~vista_core.learn.normalize.QuantileStats`);
2. ``C = DCT-II_ortho(z, axis=time)``, ``q = round(scale * C)`` clipped to ``[-max_abs, max_abs]``;
3. ``q`` flattened frequency-major (all dims of frequency 0, then frequency 1, ...), so low
   frequencies come first and the (mostly zero) high frequencies form long runs;
4. each integer becomes one character; a byte-pair-encoding model (Hugging Face ``tokenizers``,
   vocabulary ``vocab_size``) merges frequent runs into tokens.

Reconstruction bound: the DCT is orthonormal, so the time-domain error equals the coefficient
rounding error in the L2 norm; rounding errs by at most ``0.5 / scale`` per coefficient, hence the
per-dimension RMS error over the chunk is at most ``0.5 / scale`` in normalized units (when no
coefficient was clipped; :meth:`FastTokenizer.encode` counts clips in :attr:`clipped`).

Token ids ``0..vocab_size-1`` map into the *tail* of the backbone's vocabulary:
``backbone_id = backbone_vocab - 1 - skip - fast_id`` (its own inverse up to the constants).

Malformed sequences (as an autoregressive model can emit): an id outside the vocabulary raises
:class:`MalformedTokens`; a wrong number of coefficients raises in ``on_error="raise"`` mode, or,
with ``on_error="pad"`` (the documented fallback for autoregressively generated tokens), is truncated / zero-padded:
missing coefficients are the highest frequencies, so the fallback loses detail, not the trajectory.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Literal

import numpy as np
from scipy.fft import dct, idct

from vista_core.learn.normalize import QuantileStats

FORMAT_VERSION = 1
_CHAR_BASE = 0x100  # first character code used for integer -max_abs (avoids ASCII / whitespace)


class MalformedTokens(ValueError):
    """A token sequence that does not decode to an action chunk."""


@dataclass
class FastTokenizer:
    """A fitted FAST tokenizer for chunks of ``horizon`` x ``action_dim``."""

    horizon: int
    action_dim: int
    stats: QuantileStats
    scale: float
    max_abs: int
    bpe: Any  # tokenizers.Tokenizer
    clipped: int = field(default=0, compare=False)

    # --- fitting -----------------------------------------------------------------------------
    @staticmethod
    def fit(chunks: np.ndarray, *, scale: float = 10.0, vocab_size: int = 1024, max_abs: int | None = None,
            stats: QuantileStats | None = None) -> "FastTokenizer":
        """Fit normalization (unless ``stats`` is given), the coefficient range and BPE on ``chunks`` (N, H, D)."""
        from tokenizers import Tokenizer, models, trainers

        chunks = np.asarray(chunks, dtype=np.float64)
        if chunks.ndim != 3 or chunks.shape[0] == 0:
            raise ValueError(f"expected chunks of shape (N, H, D) with N > 0, got {chunks.shape}")
        _, horizon, dim = chunks.shape
        stats = stats or QuantileStats.fit(chunks)
        q = _quantize(stats.normalize(chunks), scale)
        if max_abs is None:
            max_abs = int(np.max(np.abs(q))) + 2  # a small margin over what the data needs
        alphabet = 2 * max_abs + 1
        if vocab_size < alphabet:
            raise ValueError(f"vocab_size {vocab_size} is smaller than the coefficient alphabet ({alphabet} symbols); "
                             f"raise vocab_size or lower scale")
        bpe = Tokenizer(models.BPE())
        trainer = trainers.BpeTrainer(vocab_size=vocab_size, show_progress=False, special_tokens=[],
                                      initial_alphabet=[chr(_CHAR_BASE + i) for i in range(alphabet)])
        tok = FastTokenizer(horizon, dim, stats, float(scale), max_abs, bpe)
        bpe.train_from_iterator((tok._to_text(np.clip(x, -max_abs, max_abs)) for x in q), trainer=trainer)
        return tok

    @property
    def vocab_size(self) -> int:
        return int(self.bpe.get_vocab_size())

    # --- encode / decode ---------------------------------------------------------------------
    def encode(self, chunk: np.ndarray) -> list[int]:
        """One chunk (H, D) in model units -> FAST token ids."""
        chunk = np.asarray(chunk, dtype=np.float64)
        if chunk.shape != (self.horizon, self.action_dim):
            raise ValueError(f"chunk shape {chunk.shape} != ({self.horizon}, {self.action_dim})")
        q = _quantize(self.stats.normalize(chunk), self.scale)
        over = np.abs(q) > self.max_abs
        self.clipped += int(over.sum())
        return list(self.bpe.encode(self._to_text(np.clip(q, -self.max_abs, self.max_abs))).ids)

    def decode(self, ids: Iterable[int], on_error: Literal["raise", "pad"] = "raise") -> np.ndarray:
        """FAST token ids -> chunk (H, D) in model units (see the module doc for malformed input)."""
        text = []
        for i in ids:
            piece = self.bpe.id_to_token(int(i)) if 0 <= int(i) < self.vocab_size else None
            if piece is None:
                raise MalformedTokens(f"token id {int(i)} is outside the FAST vocabulary (0..{self.vocab_size - 1})")
            text.append(piece)
        values = np.array([ord(c) - _CHAR_BASE - self.max_abs for c in "".join(text)], dtype=np.int64)
        n = self.horizon * self.action_dim
        if values.size != n:
            if on_error == "raise":
                raise MalformedTokens(f"tokens decode to {values.size} coefficients, a chunk needs {n} "
                                      f"({self.horizon} x {self.action_dim})")
            values = np.concatenate([values[:n], np.zeros(max(0, n - values.size), dtype=np.int64)])
        coef = values.reshape(self.horizon, self.action_dim) / self.scale
        return self.stats.denormalize(idct(coef, axis=0, norm="ortho"))

    # --- vocabulary mapping ------------------------------------------------------------------
    @staticmethod
    def to_backbone_ids(ids: Iterable[int], backbone_vocab: int, skip: int = 0) -> list[int]:
        """FAST ids -> ids in the tail of a backbone vocabulary of ``backbone_vocab`` entries."""
        return [backbone_vocab - 1 - skip - int(i) for i in ids]

    @staticmethod
    def from_backbone_ids(ids: Iterable[int], backbone_vocab: int, skip: int = 0) -> list[int]:
        return [backbone_vocab - 1 - skip - int(i) for i in ids]

    # --- reports -----------------------------------------------------------------------------
    def report(self, chunks: np.ndarray) -> dict[str, float]:
        """Reconstruction error (normalized units) and compression on ``chunks`` (N, H, D)."""
        chunks = np.asarray(chunks, dtype=np.float64)
        before = self.clipped
        lengths, rms, max_err = [], [], 0.0
        for c in chunks:
            ids = self.encode(c)
            lengths.append(len(ids))
            err = self.stats.normalize(self.decode(ids)) - self.stats.normalize(c)
            rms.append(float(np.sqrt(np.mean(err ** 2, axis=0)).max()))
            max_err = max(max_err, float(np.abs(err).max()))
        per_dim_tokens = self.horizon * self.action_dim  # one token per dimension per step (binning)
        mean_len = float(np.mean(lengths))
        return {"chunks": float(len(chunks)), "mean_tokens": mean_len, "max_tokens": float(np.max(lengths)),
                "binning_tokens": float(per_dim_tokens), "compression_vs_binning": per_dim_tokens / mean_len,
                "rms_error_max": float(np.max(rms)), "abs_error_max": max_err, "rms_bound": 0.5 / self.scale,
                "clipped_coefficients": float(self.clipped - before)}

    # --- persistence -------------------------------------------------------------------------
    def save(self, folder: str | Path) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        meta = {"format_version": FORMAT_VERSION, "horizon": self.horizon, "action_dim": self.action_dim,
                "scale": self.scale, "max_abs": self.max_abs, "stats": self.stats.to_json()}
        (folder / "bpe.json").write_text(self.bpe.to_str())
        (folder / "fast.json").write_text(json.dumps(meta, indent=1))
        return folder

    @staticmethod
    def load(folder: str | Path) -> "FastTokenizer":
        from tokenizers import Tokenizer

        folder = Path(folder)
        meta = json.loads((folder / "fast.json").read_text())
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{folder}: FAST tokenizer format {meta.get('format_version')} (this code reads {FORMAT_VERSION})")
        return FastTokenizer(int(meta["horizon"]), int(meta["action_dim"]), QuantileStats.from_json(meta["stats"]),
                             float(meta["scale"]), int(meta["max_abs"]), Tokenizer.from_str((folder / "bpe.json").read_text()))

    def _to_text(self, q: np.ndarray) -> str:
        return "".join(chr(_CHAR_BASE + int(v) + self.max_abs) for v in q.reshape(-1))


def _quantize(z: np.ndarray, scale: float) -> np.ndarray:
    """Normalized chunk(s) (..., H, D) -> rounded scaled DCT coefficients, same shape."""
    return np.rint(dct(z, axis=-2, norm="ortho") * scale).astype(np.int64)
