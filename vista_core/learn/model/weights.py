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


def map_key(k: str) -> str | None:
    """Checkpoint key -> our parameter name (None: not ours)."""
    if k.startswith(_PI05 + "paligemma."):
        return _paligemma_key(k[len(_PI05 + "paligemma."):])
    if k.startswith(_PI05 + "gemma_expert.model."):
        rest = k[len(_PI05 + "gemma_expert.model."):]
        return "expert." + rest if rest.startswith(("layers.", "norm.")) else None
    if k.split(".")[0] in ("action_in_proj", "action_out_proj", "time_mlp_in", "time_mlp_out"):
        return "expert." + k
    return _paligemma_key(k)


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
