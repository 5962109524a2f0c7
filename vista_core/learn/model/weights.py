"""Loading pretrained PaliGemma or π0.5 weights from a local folder (``*.safetensors``).

Recognised key layouts, mapped onto :class:`~vista_core.learn.model.vista.VistaModel`:

* Hugging Face PaliGemma, transformers < 4.52: ``vision_tower.*``, ``multi_modal_projector.*``,
  ``language_model.model.*``, ``language_model.lm_head.*`` -> ``backbone.<same>``;
* Hugging Face PaliGemma, transformers >= 4.52: ``model.vision_tower.*``,
  ``model.multi_modal_projector.*``, ``model.language_model.*`` (-> ``language_model.model.*``),
  ``lm_head.*``;
* π0.5 in PyTorch (openpi / LeRobot ``pi05``): ``paligemma_with_expert.paligemma.`` + one of the
  PaliGemma layouts, ``paligemma_with_expert.gemma_expert.model.layers.*`` / ``.norm.*`` ->
  ``expert.layers.*`` / ``expert.norm.*``, and ``action_in_proj``, ``action_out_proj``,
  ``time_mlp_in``, ``time_mlp_out`` -> ``expert.*``.

Loading reports missing, unexpected and shape-mismatched keys instead of guessing; tensors
whose shape does not match are left at their initial values.
"""

from __future__ import annotations

from pathlib import Path

import torch

from vista_core.learn.model.vista import VistaModel

_PI05 = "paligemma_with_expert."


def _paligemma_key(k: str) -> str | None:
    if k.startswith(("vision_tower.", "multi_modal_projector.", "language_model.model.", "language_model.lm_head.")):
        return "backbone." + k
    if k.startswith("model.vision_tower.") or k.startswith("model.multi_modal_projector."):
        return "backbone." + k[len("model."):]
    if k.startswith("model.language_model."):
        return "backbone.language_model.model." + k[len("model.language_model."):]
    if k.startswith("lm_head."):
        return "backbone.language_model." + k
    return None


_EXPERT_PROJ = ("action_in_proj", "action_out_proj", "time_mlp_in", "time_mlp_out")


def map_key(k: str) -> str | None:
    """Checkpoint key -> our parameter name (None: not ours). A LeRobot ``PI05Policy`` saves its
    ``PI05Pytorch`` under ``model.``; openpi's conversion has no prefix; both are read."""
    if k.startswith("model.") and k[len("model."):].startswith((_PI05,) + tuple(p + "." for p in _EXPERT_PROJ)):
        k = k[len("model."):]
    if k.startswith(_PI05 + "paligemma."):
        return _paligemma_key(k[len(_PI05 + "paligemma."):])
    if k.startswith(_PI05 + "gemma_expert.model."):
        rest = k[len(_PI05 + "gemma_expert.model."):]
        return "expert." + rest if rest.startswith(("layers.", "norm.")) else None
    if k.split(".")[0] in _EXPERT_PROJ:
        return "expert." + k
    return _paligemma_key(k)


def pi05_key(name: str) -> str:
    """Our parameter name -> its key in LeRobot's ``PI05Pytorch`` (transformers >= 4.52 layout);
    the inverse of :func:`map_key` on π0.5 keys."""
    if name.startswith("backbone.vision_tower.") or name.startswith("backbone.multi_modal_projector."):
        return _PI05 + "paligemma.model." + name[len("backbone."):]
    if name.startswith("backbone.language_model.model."):
        return _PI05 + "paligemma.model.language_model." + name[len("backbone.language_model.model."):]
    if name.startswith("backbone.language_model.lm_head."):
        return _PI05 + "paligemma." + name[len("backbone.language_model."):]
    if name.startswith(("expert.layers.", "expert.norm.")):
        return _PI05 + "gemma_expert.model." + name[len("expert."):]
    if name.startswith("expert.") and name.split(".")[1] in _EXPERT_PROJ:
        return name[len("expert."):]
    raise KeyError(f"{name}: no π0.5 counterpart")


def to_pi05_state_dict(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Our state dict in π0.5's key layout (same tensors), e.g. to save as ``model.safetensors``
    for LeRobot (which adds its ``model.`` prefix when loading such a file)."""
    return {pi05_key(k): v for k, v in state.items()}


def load_pretrained(model: VistaModel, folder: str | Path) -> dict[str, list[str]]:
    """Copy matching tensors from ``folder/*.safetensors`` into ``model``; returns a report
    ``{"loaded", "missing", "unexpected", "mismatched"}`` (lists of keys)."""
    from safetensors import safe_open

    files = sorted(Path(folder).glob("*.safetensors"))
    if not files:
        raise FileNotFoundError(f"{folder}: no *.safetensors weights found")
    own = model.state_dict()
    loaded, unexpected, mismatched = [], [], []
    with torch.no_grad():
        for f in files:
            with safe_open(str(f), framework="pt") as fh:
                for k in fh.keys():
                    name = map_key(k)
                    if name is None or name not in own:
                        unexpected.append(k)
                        continue
                    t = fh.get_tensor(k)
                    if tuple(t.shape) != tuple(own[name].shape):
                        mismatched.append(f"{k}: {tuple(t.shape)} vs {tuple(own[name].shape)}")
                        continue
                    own[name].copy_(t.to(own[name].dtype))
                    loaded.append(name)
    done = set(loaded)
    tied = {"backbone.language_model.lm_head.weight"} if "backbone.language_model.model.embed_tokens.weight" in done else set()
    missing = [k for k in own if k not in done and k not in tied]
    return {"loaded": loaded, "missing": missing, "unexpected": unexpected, "mismatched": mismatched}
