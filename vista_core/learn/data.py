"""Training samples: action chunks from a LeRobot dataset, QA pairs from UMI-VQA shards.

Prompts (SPEC §8): an action sample is ``<bos>Task: {task}, State: {s_1 … s_D};\nAction: `` with
the state normalized and cut into ``state_bins`` bins, followed by its target, the FAST tokens of
the chunk (mapped into the vocabulary's tail) and ``<eos>``. A VQA sample is ``<bos>{question}\n``
followed by the answer tokens and ``<eos>``; it carries one image (the second camera slot is
empty).

Actions are in *model units*: pose dims relative to the chunk-start state (delta), gripper
absolute, then quantile-normalized (the FAST tokenizer's statistics) and zero-padded to
``action_dim``. Chunk steps past the episode end repeat the last frame and are masked out, as
LeRobot's ``action_is_pad`` says.

Batches are drawn deterministically: step ``k`` of a run with seed ``s`` always gets the same
samples (:class:`MixtureSampler`), so a resumed run sees exactly the batches it would have seen.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from vista_core.learn.batch import Batch
from vista_core.learn.fast import FastTokenizer
from vista_core.learn.model.config import ModelConfig
from vista_core.learn.normalize import QuantileStats, delta_mask_from_names, discretize, pad_to, to_delta
from vista_core.learn.text import TextTokenizer

IMAGE_PREFIX = "observation.images."


# --- raw sources -------------------------------------------------------------------------------
class ActionSource:
    """Action samples of a LeRobot dataset (one per frame), read through lerobot's API (its Parquet
    tables memory-mapped by Arrow; video frames decoded per sample). ``cache`` keeps up to
    ``cache_size`` decoded samples (least recently used evicted), so memory stays bounded."""

    def __init__(self, root: str | Path, horizon: int, cache: bool = False, repo_id: str = "vista/export",
                 cache_size: int = 4096):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

        self.root = Path(root)
        if not (self.root / "meta" / "info.json").exists():
            raise FileNotFoundError(f"{self.root} is not a LeRobot dataset (no meta/info.json); "
                                    "export one with `vista export` or `vista train example-data`")
        meta = LeRobotDatasetMetadata(repo_id, root=self.root)
        self.fps = int(meta.fps)
        self.horizon = horizon
        self.ds = LeRobotDataset(repo_id, root=self.root, delta_timestamps={"action": [k / self.fps for k in range(horizon)]})
        feats = meta.features
        self.camera_keys = sorted(k for k, f in feats.items() if k.startswith(IMAGE_PREFIX) and f["dtype"] in ("video", "image"))
        self.action_names = list(feats["action"]["names"] or [f"a{i}" for i in range(feats["action"]["shape"][0])])
        self.state_dim = int(feats["observation.state"]["shape"][0])
        self.action_dim = int(feats["action"]["shape"][0])
        from vista_core.learn.stream import LRU

        self._cache = LRU(cache_size) if cache else None
        selection = self.root / "meta" / "vista_selection.json"
        self.selection = json.loads(selection.read_text()) if selection.exists() else None

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> dict[str, Any]:
        if self._cache is not None:
            return self._cache.get(int(i), lambda: self._read(int(i)))
        return self._read(int(i))

    def _read(self, i: int) -> dict[str, Any]:
        item = self.ds[i]
        return {"images": [item[k] for k in self.camera_keys], "state": item["observation.state"].numpy().astype(np.float64),
                "actions": item["action"].numpy().astype(np.float64), "is_pad": item["action_is_pad"].numpy().astype(bool),
                "task": item["task"]}

    def raw_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(episode index (N,), state (N, Ds), action (N, Da)) of every frame, from the Parquet files."""
        import pyarrow.parquet as pq

        files = sorted((self.root / "data").rglob("*.parquet"))
        tables = [pq.read_table(f, columns=["episode_index", "frame_index", "observation.state", "action"]) for f in files]
        ep = np.concatenate([t.column("episode_index").to_numpy() for t in tables])
        st = np.concatenate([np.asarray(t.column("observation.state").to_pylist(), dtype=np.float64) for t in tables])
        ac = np.concatenate([np.asarray(t.column("action").to_pylist(), dtype=np.float64) for t in tables])
        return ep, st, ac

    def delta_chunks(self, delta_mask: np.ndarray, max_chunks: int | None = None, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Delta action chunks (N, H, Da) and states (N, Ds) for sampled frames (chunk ends padded by the
        last frame, as LeRobot does) — the data the tokenizer and statistics are fitted on."""
        ep, st, ac = self.raw_arrays()
        starts = np.arange(len(ep))
        if max_chunks is not None and len(starts) > max_chunks:
            starts = np.sort(np.random.default_rng(seed).choice(starts, max_chunks, replace=False))
        episodes, which = np.unique(ep, return_inverse=True)
        last = np.zeros(len(episodes), dtype=np.int64)
        np.maximum.at(last, which, np.arange(len(ep)))  # last row of each episode, in one pass
        ends = last[which]
        idx = np.minimum(starts[:, None] + np.arange(self.horizon)[None, :], ends[starts][:, None])
        return to_delta(ac[idx], st[starts], delta_mask), st


class VQASource:
    """QA pairs of a built UMI-VQA dataset (following its manifest), streamed: rows are read one
    Parquet row group at a time (at most ``max_row_groups`` held) and decoded images kept in a
    bounded cache (``image_cache`` entries), so memory does not grow with the dataset. Draw
    indices in :meth:`order` (a windowed shuffle over the row groups) to read each row group once
    per window instead of once per sample."""

    def __init__(self, root: str | Path, *, max_row_groups: int = 8, image_cache: int = 1024):
        from vista_core.learn.stream import LRU, ParquetRows

        self.root = Path(root)
        if not (self.root / "manifest.json").exists():
            raise FileNotFoundError(f"{self.root} is not a UMI-VQA build (no manifest.json)")
        manifest = json.loads((self.root / "manifest.json").read_text())
        files = [self.root / s["path"] for s in manifest.get("shard_details", [])]
        self.rows = ParquetRows(files, ["question", "answer", "image"], max_groups=max_row_groups)
        self.window = max_row_groups
        self._images = LRU(image_cache)

    def __len__(self) -> int:
        return len(self.rows)

    def order(self, seed: int = 0):
        """The stream order (position -> row) for ``seed``: a windowed shuffle whose window is the
        row groups this source holds at once (:class:`~vista_core.learn.stream.WindowedOrder`)."""
        from vista_core.learn.stream import WindowedOrder

        return WindowedOrder(self.rows.group_rows, window=self.window, seed=seed)

    def __getitem__(self, i: int) -> dict[str, Any]:
        import cv2

        row = self.rows.row(int(i))

        def decode() -> np.ndarray:
            img = cv2.imdecode(np.frombuffer(row["image"], dtype=np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"VQA row {i}: image bytes do not decode")
            return img[:, :, ::-1].copy()  # RGB

        return {"image": self._images.get(int(i), decode), "question": row["question"], "answer": row["answer"]}


# --- preprocessing shared by training and inference -------------------------------------------
@dataclass
class Preprocessor:
    """Turns raw observations / samples into model inputs (and model outputs back into actions)."""

    model: ModelConfig
    text: TextTokenizer
    fast: FastTokenizer
    state_stats: QuantileStats
    delta_mask: np.ndarray
    camera_keys: list[str] = field(default_factory=list)

    @property
    def action_stats(self) -> QuantileStats:
        return self.fast.stats

    def image_tensor(self, image: np.ndarray | torch.Tensor) -> torch.Tensor:
        """HxWx3 uint8 RGB, or 3xHxW float in [0, 1] -> 3xSxS float in [-1, 1]."""
        if isinstance(image, np.ndarray):
            t = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float() / 255.0
        else:
            t = image.float()
        s = self.model.vision.image_size
        if t.shape[-2:] != (s, s):
            t = F.interpolate(t[None], size=(s, s), mode="bilinear", antialias=True, align_corners=False)[0]
        return t.clamp(0, 1) * 2 - 1

    def prompt_ids(self, task: str, state: np.ndarray) -> list[int]:
        bins = discretize(self.state_stats.normalize(state), self.model.state_bins)
        text = f"Task: {task.strip()}, State: {' '.join(str(int(b)) for b in bins)};\nAction: "
        return [self.text.bos_id] + self.text.encode(text)

    def fast_target(self, delta_chunk: np.ndarray) -> list[int]:
        vocab = self.model.text.vocab_size
        ids = FastTokenizer.to_backbone_ids(self.fast.encode(delta_chunk), vocab, self.model.fast_skip)
        return ids + [self.text.eos_id]

    def _fit_text(self, prompt: list[int], target: list[int]) -> tuple[list[int], list[int]]:
        room = self.model.max_text_tokens
        if len(prompt) + len(target) <= room:
            return prompt, target
        if len(prompt) >= room:
            return prompt[:room - 1], target[-1:] if target else []
        return prompt, target[: room - len(prompt)]

    def action_sample(self, item: dict[str, Any], with_target: bool = True) -> dict[str, Any]:
        h, a_dim = self.model.horizon, self.model.action_dim
        delta = to_delta(item["actions"], item["state"], self.delta_mask)
        norm = self.action_stats.normalize(delta)
        real = delta.shape[-1]
        mask = np.zeros((h, a_dim), dtype=bool)
        mask[:, :real] = ~item["is_pad"][:, None]
        prompt = self.prompt_ids(item["task"], item["state"])
        target = self.fast_target(delta) if with_target else []
        prompt, target = self._fit_text(prompt, target)
        return {"images": [self.image_tensor(im) for im in item["images"]], "prompt": prompt, "target": target,
                "actions": pad_to(norm, a_dim), "action_mask": mask, "has_actions": True,
                "state": pad_to(self.state_stats.normalize(item["state"]), self.model.state_dim)}

    def vqa_sample(self, item: dict[str, Any]) -> dict[str, Any]:
        prompt = [self.text.bos_id] + self.text.encode(item["question"].strip() + "\n")
        target = self.text.encode(item["answer"].strip()) + [self.text.eos_id]
        prompt, target = self._fit_text(prompt, target)
        h, a_dim = self.model.horizon, self.model.action_dim
        return {"images": [self.image_tensor(item["image"])], "prompt": prompt, "target": target,
                "actions": np.zeros((h, a_dim)), "action_mask": np.zeros((h, a_dim), dtype=bool), "has_actions": False,
                "state": np.zeros(self.model.state_dim)}

    def collate(self, samples: list[dict[str, Any]]) -> Batch:
        c, s = self.model.num_cameras, self.model.vision.image_size
        images = torch.zeros(len(samples), c, 3, s, s)
        image_mask = torch.zeros(len(samples), c, dtype=torch.bool)
        for i, smp in enumerate(samples):
            for j, im in enumerate(smp["images"][:c]):
                images[i, j] = im
                image_mask[i, j] = True
        return Batch(images=images, image_mask=image_mask,
                     prompt=[torch.tensor(x["prompt"], dtype=torch.long) for x in samples],
                     target=[torch.tensor(x["target"], dtype=torch.long) for x in samples],
                     actions=torch.tensor(np.stack([x["actions"] for x in samples]), dtype=torch.float32),
                     action_mask=torch.tensor(np.stack([x["action_mask"] for x in samples])),
                     has_actions=torch.tensor([x["has_actions"] for x in samples]),
                     state=torch.tensor(np.stack([x["state"] for x in samples]), dtype=torch.float32))

    def to_json(self) -> dict[str, Any]:
        return {"state_stats": self.state_stats.to_json(), "delta_mask": self.delta_mask.tolist(), "camera_keys": self.camera_keys}


# --- sampling ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class MixtureSampler:
    """Batch composition for step ``k``: each slot is an action sample with probability
    ``action_ratio``, else a VQA sample. Action indices uniform; VQA indices uniform, or with
    ``vqa_order`` (a stream order, :meth:`VQASource.order`) the row at stream position
    ``k * batch_size + slot``. Pure function of (seed, step): a resumed run draws the same."""

    n_action: int
    n_vqa: int
    action_ratio: float
    batch_size: int
    seed: int = 0
    vqa_order: Any = field(default=None, compare=False, repr=False)

    def indices(self, step: int) -> list[tuple[str, int]]:
        rng = np.random.default_rng([self.seed, step])
        kinds = rng.random(self.batch_size) < self.action_ratio
        if self.n_vqa == 0:
            kinds[:] = True
        if self.n_action == 0:
            kinds[:] = False
        out = []
        for slot, is_action in enumerate(kinds):
            if is_action:
                out.append(("action", int(rng.integers(self.n_action))))
            elif self.vqa_order is not None:
                out.append(("vqa", self.vqa_order(step * self.batch_size + slot)))
            else:
                out.append(("vqa", int(rng.integers(self.n_vqa))))
        return out


def delta_mask_for(names: list[str], state_dim: int, action_dim: int, enabled: bool) -> np.ndarray:
    """Which action dims are delta (pose) — none when delta actions are off or dims differ from state."""
    if not enabled:
        return np.zeros(action_dim, dtype=bool)
    if state_dim != action_dim:
        raise ValueError(f"delta actions need state and action of the same layout ({state_dim} vs {action_dim} dims)")
    return delta_mask_from_names(names)
