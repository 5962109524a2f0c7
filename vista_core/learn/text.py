"""Text tokenizers for prompts and answers.

``bytes``: UTF-8 bytes, ids 4..259, specials pad 0 / bos 1 / eos 2 (the ``tiny`` preset; needs no
files). ``pretrained``: the PaliGemma SentencePiece tokenizer from a local folder through
``transformers.AutoTokenizer`` (the ``pi05`` preset). The FAST ids live in the vocabulary's tail
(see :mod:`vista_core.learn.fast`), above every id these tokenizers produce for text.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol


class TextTokenizer(Protocol):
    pad_id: int
    bos_id: int
    eos_id: int

    def encode(self, text: str) -> list[int]: ...

    def decode(self, ids: list[int]) -> str: ...


class ByteTokenizer:
    """UTF-8 byte tokenizer (no vocabulary file)."""

    pad_id, bos_id, eos_id = 0, 1, 2
    offset = 4
    text_vocab = 260

    def encode(self, text: str) -> list[int]:
        return [b + self.offset for b in text.encode("utf-8")]

    def decode(self, ids: list[int]) -> str:
        return bytes(i - self.offset for i in ids if self.offset <= i < self.text_vocab).decode("utf-8", errors="replace")


class PretrainedTokenizer:
    """A Hugging Face tokenizer stored in a local folder (e.g. PaliGemma's ``tokenizer.model``)."""

    def __init__(self, folder: str | Path):
        from transformers import AutoTokenizer

        folder = Path(folder)
        if not folder.exists():
            raise FileNotFoundError(f"tokenizer folder {folder} does not exist (download PaliGemma's tokenizer there)")
        self._tok = AutoTokenizer.from_pretrained(str(folder), local_files_only=True)
        self.pad_id = int(self._tok.pad_token_id if self._tok.pad_token_id is not None else 0)
        self.bos_id = int(self._tok.bos_token_id)
        self.eos_id = int(self._tok.eos_token_id)

    def encode(self, text: str) -> list[int]:
        return list(self._tok.encode(text, add_special_tokens=False))

    def decode(self, ids: list[int]) -> str:
        return self._tok.decode(ids, skip_special_tokens=True)


def make_text_tokenizer(kind: str, folder: str | Path | None = None) -> TextTokenizer:
    if kind == "bytes":
        return ByteTokenizer()
    if kind == "pretrained":
        if folder is None:
            raise ValueError("the pretrained text tokenizer needs a folder (model.weights / tokenizer path)")
        return PretrainedTokenizer(folder)
    raise ValueError(f"unknown text tokenizer {kind!r}")
