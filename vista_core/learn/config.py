"""Training configuration (one YAML file for all three stages).

A file holds common keys plus optional ``stage1:`` / ``stage2:`` / ``finetune:`` sections; the
section of the stage being run is merged over the common keys, then ``--set key.sub=value``
overrides. Relative paths resolve against the current directory. Defaults follow SPEC §8 and
π0.5's recipe (AdamW β = (0.9, 0.95), warm-up then cosine decay, gradient clipping at 1.0,
batch 32, chunk 50; fine-tune lr 5e-5 over 40k steps).
"""

from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, Field

Stage = Literal["stage1", "stage2", "finetune"]
STAGES: tuple[str, ...] = ("stage1", "stage2", "finetune")


class DataConfig(BaseModel):
    lerobot: str | None = Field(None, description="LeRobot dataset folder (an export of validated episodes)")
    vqa: str | None = Field(None, description="UMI-VQA build folder (Stage 1 co-training)")
    action_ratio: float = Field(0.5, ge=0, le=1, description="share of action samples in a Stage 1 batch")
    cache_samples: bool = Field(False, description="keep decoded samples in memory (small datasets)")
    fit_chunks: int = Field(20_000, ge=1, description="chunks sampled to fit the FAST tokenizer and statistics")
    require_strict: bool = Field(True, description="fine-tune only on an export made with the strict per-robot policy")


class OptimConfig(BaseModel):
    lr: float = Field(5e-5, gt=0)
    min_lr_ratio: float = Field(0.1, ge=0, le=1, description="cosine decays to lr * this at the last step")
    warmup_steps: int = Field(1000, ge=0)
    betas: tuple[float, float] = (0.9, 0.95)
    eps: float = 1e-8
    weight_decay: float = 1e-10
    grad_clip: float = Field(1.0, gt=0)


class ScaleConfig(BaseModel):
    num_workers: int = Field(0, ge=0, description="0: this process; N >= 1: Ray Train TorchTrainer with N DDP workers")
    use_gpu: bool = False
    cpus_per_worker: float = Field(1.0, gt=0)
    ray_address: str | None = Field(None, description="Ray cluster address (None: start or join a local one)")


class TrainConfig(BaseModel):
    stage: Stage = "stage1"
    name: str = Field("vista", description="model name in the registry")
    registry: str = "registry"
    preset: Literal["tiny", "pi05"] = "pi05"
    model: dict[str, Any] = Field(default_factory=dict, description="overrides of the preset's fields")
    weights: str | None = Field(None, description="folder with PaliGemma / π0.5 weights and tokenizer (pi05)")
    init_from: str | None = Field(None, description="checkpoint folder, 'latest:<stage>' or '<name>@v<N>' in the registry")
    data: DataConfig = Field(default_factory=DataConfig)
    optim: OptimConfig = Field(default_factory=OptimConfig)
    scale: ScaleConfig = Field(default_factory=ScaleConfig)
    steps: int = Field(30_000, ge=1)
    batch_size: int = Field(32, ge=1)
    seed: int = 0
    precision: Literal["fp32", "bf16"] = "fp32"
    device: str = Field("auto", description="auto | cpu | cuda | cuda:N")
    checkpoint_every: int = Field(1000, ge=1)
    keep_checkpoints: int = Field(2, ge=1)
    log_every: int = Field(10, ge=1)
    delta_actions: bool = True
    fast_scale: float = Field(10.0, gt=0)
    finetune_token_weight: float = Field(1.0, ge=0, description="fine-tune: weight of the FAST token loss next to the flow loss")
    verify_frozen: bool = Field(True, description="stage 2: hash the backbone before and after and fail if it changed")

    def run_id(self, inputs: dict[str, Any] | None = None) -> str:
        """Identity of the run: the config without how long it runs, how often it saves, where the
        registry is and how it is spread, plus ``inputs`` (fingerprints of the data and the
        initial weights, so a changed dataset or a new ``latest:stage1`` is a new run)."""
        d = json.loads(self.model_dump_json())
        for k in ("steps", "checkpoint_every", "keep_checkpoints", "log_every", "scale", "device", "verify_frozen", "registry"):
            d.pop(k, None)
        d["data"].pop("cache_samples", None)
        d["inputs"] = inputs or {}
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


class ConfigKeyError(ValueError):
    """A key the configuration schema does not have (the message names the nearest valid ones)."""


def _schema_at(path: list[str], where: str) -> Any:
    """The schema class the dotted ``path`` leads to in :class:`TrainConfig` (``model.*`` is the
    model preset's :class:`~vista_core.learn.model.config.ModelConfig`); None for a plain or
    free-form value. Raises :class:`ConfigKeyError`, naming the nearest valid keys, for a key the
    schema does not have."""
    import difflib

    from vista_core.learn.model.config import ModelConfig

    cls: Any = TrainConfig
    for i, part in enumerate(path):
        fields = getattr(cls, "model_fields", None)
        if fields is None:
            return None  # inside a free-form value: nothing more to check
        if part not in fields:
            prefix = ".".join(path[:i])
            names = sorted(fields)
            near = difflib.get_close_matches(part, names, n=3, cutoff=0.5)
            shown = [f"{prefix}.{n}" if prefix else n for n in (near or names)]
            raise ConfigKeyError(f"{where}: unknown key {'.'.join(path[:i + 1])!r}; "
                                 f"{'did you mean' if near else 'valid keys here:'} {', '.join(shown)}")
        cls = ModelConfig if (cls is TrainConfig and part == "model") else _model_in(fields[part].annotation)
    return cls


def _model_in(annotation: Any) -> Any:
    """The BaseModel class ``annotation`` is, or holds (``X | None``); None when there is none."""
    import typing

    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for a in typing.get_args(annotation):
        if isinstance(a, type) and issubclass(a, BaseModel):
            return a
    return None


def _check_mapping(d: dict[str, Any], where: str, prefix: list[str] | None = None) -> None:
    """Every key of a (nested) config mapping must exist in the schema."""
    for k, v in d.items():
        path = [*(prefix or []), str(k)]
        sub = _schema_at(path, where)
        if isinstance(v, dict) and sub is not None:
            _check_mapping(v, where, path)


def parse_override(item: str) -> dict[str, Any]:
    """``a.b=value`` -> ``{"a": {"b": value}}`` (value parsed as YAML)."""
    if "=" not in item:
        raise ValueError(f"override {item!r} is not key=value")
    key, raw = item.split("=", 1)
    value: Any = yaml.safe_load(raw)
    for part in reversed(key.strip().split(".")):
        value = {part: value}
    return value


def load_config(path: str | Path | None, stage: str, overrides: list[str] | None = None, extra: dict[str, Any] | None = None) -> TrainConfig:
    if stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r} (one of {', '.join(STAGES)})")
    raw: dict[str, Any] = {}
    if path is not None:
        raw = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(raw, dict):
            raise ValueError(f"{path}: a training config is a mapping")
    sections = {s: raw.pop(s, None) or {} for s in STAGES}
    where = str(path) if path is not None else "config"
    _check_mapping(raw, where)
    for name, sec in sections.items():
        if not isinstance(sec, dict):
            raise ValueError(f"{where}: {name}: a stage section is a mapping")
        _check_mapping(sec, f"{where} ({name}:)")
    merged = _merge(raw, sections[stage])
    for item in overrides or []:
        over = parse_override(item)
        key = next(iter(over))
        if key in STAGES:  # `stage1.steps=60`: that stage's section; for another stage, nothing to do now
            _check_mapping(over[key] if isinstance(over[key], dict) else {}, f"--set {item}")
            if not isinstance(over[key], dict):
                raise ConfigKeyError(f"--set {item}: a stage section takes keys (e.g. {key}.steps=100)")
            if key != stage:
                continue
            over = over[key]
        else:
            _check_mapping(over, f"--set {item}")
        merged = _merge(merged, over)
    merged = _merge(merged, extra or {})
    merged["stage"] = stage
    return TrainConfig.model_validate(merged)
