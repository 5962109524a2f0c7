"""Checkpoints and the model registry.

A checkpoint is a folder::

    model.safetensors        weights (shared tensors, e.g. Gemma's tied embedding, stored once)
    model_config.json        :class:`~vista_core.learn.model.config.ModelConfig`
    preprocess.json          state statistics, delta mask, camera keys, text tokenizer kind
    fast/                    the FAST tokenizer (BPE + action statistics)
    text_tokenizer/          the pretrained text tokenizer (``pi05`` only)
    train_config.json        the :class:`~vista_core.learn.config.TrainConfig` that produced it
    selection.json           the catalog selection of the training data (from the export)
    checkpoint.json          stage, step, run id, metrics, sha256 of the weights
    optimizer.safetensors + optimizer.json   (step checkpoints only: what resuming needs)

The registry keeps, per model name, ``REGISTRY/<name>/runs/<run_id>/step-NNNNNNNN/`` (resume
points of each run) and ``REGISTRY/<name>/vNNNN/`` (released versions), indexed by
``REGISTRY/<name>/registry.json``. Every folder is written under a temporary name and renamed;
the index is replaced atomically.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vista_core import atomic
from vista_core.learn.data import Preprocessor
from vista_core.learn.fast import FastTokenizer
from vista_core.learn.model import ModelConfig, VistaModel
from vista_core.learn.normalize import QuantileStats
from vista_core.learn.text import ByteTokenizer, PretrainedTokenizer

WEIGHTS = "model.safetensors"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save_checkpoint(folder: str | Path, model: VistaModel, pre: Preprocessor, *, meta: dict[str, Any],
                    train_config: dict[str, Any] | None = None, selection: Any = None,
                    optimizer: torch.optim.Optimizer | None = None, text_tokenizer_src: str | Path | None = None) -> Path:
    """Write a checkpoint folder atomically (``folder`` must not exist yet)."""
    from safetensors.torch import save_model

    folder = Path(folder)
    if folder.exists():
        raise FileExistsError(f"checkpoint {folder} exists")
    with atomic.new_folder(folder) as tmp:
        save_model(model, str(tmp / WEIGHTS))
        (tmp / "model_config.json").write_text(model.cfg.model_dump_json(indent=1))
        (tmp / "preprocess.json").write_text(json.dumps({**pre.to_json(), "text_tokenizer": model.cfg.text_tokenizer}, indent=1))
        pre.fast.save(tmp / "fast")
        if model.cfg.text_tokenizer == "pretrained" and text_tokenizer_src is not None:
            from transformers import AutoTokenizer

            AutoTokenizer.from_pretrained(str(text_tokenizer_src), local_files_only=True).save_pretrained(str(tmp / "text_tokenizer"))
        (tmp / "train_config.json").write_text(json.dumps(train_config or {}, indent=1, default=str))
        (tmp / "selection.json").write_text(json.dumps(selection, indent=1, default=str))
        if optimizer is not None:
            _save_optimizer(optimizer, tmp)
        meta = {**meta, "weights_sha256": _sha256(tmp / WEIGHTS), "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        (tmp / "checkpoint.json").write_text(json.dumps(meta, indent=1, default=str))
    return folder


def load_preprocessor(folder: str | Path, model_cfg: ModelConfig) -> Preprocessor:
    folder = Path(folder)
    pj = json.loads((folder / "preprocess.json").read_text())
    text = ByteTokenizer() if pj["text_tokenizer"] == "bytes" else PretrainedTokenizer(folder / "text_tokenizer")
    return Preprocessor(model=model_cfg, text=text, fast=FastTokenizer.load(folder / "fast"),
                        state_stats=QuantileStats.from_json(pj["state_stats"]), delta_mask=np.asarray(pj["delta_mask"], dtype=bool),
                        camera_keys=list(pj.get("camera_keys", [])))


def load_checkpoint(folder: str | Path, device: str | torch.device = "cpu") -> tuple[VistaModel, Preprocessor, dict[str, Any]]:
    """(model on ``device``, preprocessor, checkpoint.json) of a checkpoint folder."""
    from safetensors.torch import load_model

    folder = Path(folder)
    if not (folder / WEIGHTS).exists():
        raise FileNotFoundError(f"{folder} is not a VISTA checkpoint (no {WEIGHTS})")
    cfg = ModelConfig.model_validate_json((folder / "model_config.json").read_text())
    model = VistaModel(cfg)
    load_model(model, str(folder / WEIGHTS), strict=True)
    model.to(device)
    return model, load_preprocessor(folder, cfg), json.loads((folder / "checkpoint.json").read_text())


def _save_optimizer(opt: torch.optim.Optimizer, folder: Path) -> None:
    from safetensors.torch import save_file

    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{idx}.{k}"] = v.detach().cpu().contiguous()
            else:
                scalars[f"{idx}.{k}"] = v
    save_file(tensors, str(folder / "optimizer.safetensors"))
    (folder / "optimizer.json").write_text(json.dumps({"param_groups": sd["param_groups"], "scalars": scalars}))


def load_optimizer(opt: torch.optim.Optimizer, folder: str | Path) -> None:
    from safetensors.torch import load_file

    folder = Path(folder)
    tensors = load_file(str(folder / "optimizer.safetensors"))
    extra = json.loads((folder / "optimizer.json").read_text())
    state: dict[int, dict[str, Any]] = {}
    for key, v in list(tensors.items()) + list(extra["scalars"].items()):
        idx, name = key.split(".", 1)
        state.setdefault(int(idx), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": extra["param_groups"]})


# --- registry ----------------------------------------------------------------------------------
class Registry:
    """Versioned checkpoints under one folder (see the module doc)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def _index_path(self, name: str) -> Path:
        return self.root / name / "registry.json"

    def index(self, name: str) -> dict[str, Any]:
        p = self._index_path(name)
        return json.loads(p.read_text()) if p.exists() else {"name": name, "versions": [], "published": None}

    def run_dir(self, name: str, run_id: str) -> Path:
        return self.root / name / "runs" / run_id

    def step_checkpoints(self, name: str, run_id: str) -> list[Path]:
        d = self.run_dir(name, run_id)
        return sorted(p for p in d.glob("step-*") if (p / "checkpoint.json").exists()) if d.exists() else []

    def register(self, name: str, src: Path, meta: dict[str, Any]) -> dict[str, Any]:
        """Copy the checkpoint ``src`` (without optimizer state) to the next version; returns its entry."""
        idx = self.index(name)
        version = 1 + max((v["version"] for v in idx["versions"]), default=0)
        dest = self.root / name / f"v{version:04d}"
        with atomic.new_folder(dest) as tmp:
            shutil.copytree(src, tmp, ignore=shutil.ignore_patterns("optimizer.*"), dirs_exist_ok=True)
        sha = json.loads((dest / "checkpoint.json").read_text()).get("weights_sha256", "")
        entry = {"version": version, "path": str(dest.resolve()), "weights_sha256": sha, **meta, "published": False,
                 "registered": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        idx["versions"].append(entry)
        atomic.write_json(self._index_path(name), idx)
        return entry

    def find(self, name: str, **match: Any) -> dict[str, Any] | None:
        """Newest version whose entry matches every ``key=value``."""
        hits = [v for v in self.index(name)["versions"] if all(v.get(k) == val for k, val in match.items())]
        return max(hits, key=lambda v: v["version"]) if hits else None

    def resolve(self, spec: str, default_name: str) -> Path:
        """``latest:<stage>``, ``<name>@v<N>`` / ``<name>@latest`` / ``<name>@published``, or a folder."""
        if spec.startswith("latest:"):
            hit = self.find(default_name, stage=spec.split(":", 1)[1])
            if hit is None:
                raise FileNotFoundError(f"no {spec.split(':', 1)[1]} version of {default_name!r} in {self.root}")
            return Path(hit["path"])
        if "@" in spec and not Path(spec).exists():
            name, ver = spec.split("@", 1)
            idx = self.index(name)
            if ver == "latest":
                hit = max(idx["versions"], key=lambda v: v["version"], default=None)
            elif ver == "published":
                hit = next((v for v in idx["versions"] if v["version"] == idx.get("published")), None)
            else:
                hit = next((v for v in idx["versions"] if v["version"] == int(ver.lstrip("v"))), None)
            if hit is None:
                raise FileNotFoundError(f"{spec}: no such version in {self.root}")
            return Path(hit["path"])
        p = Path(spec)
        if not (p / WEIGHTS).exists():
            raise FileNotFoundError(f"{spec}: not a checkpoint folder, 'latest:<stage>' or '<name>@v<N>'")
        return p

    def publish(self, name: str, version: int | None = None) -> dict[str, Any]:
        """Mark ``version`` (default: the newest) as the published one; returns its entry."""
        idx = self.index(name)
        if not idx["versions"]:
            raise FileNotFoundError(f"{name!r} has no versions in {self.root}")
        version = version or max(v["version"] for v in idx["versions"])
        entry = next((v for v in idx["versions"] if v["version"] == version), None)
        if entry is None:
            raise FileNotFoundError(f"{name!r} has no version {version}")
        for v in idx["versions"]:
            v["published"] = v["version"] == version
        idx["published"] = version
        atomic.write_json(self._index_path(name), idx)
        return entry
