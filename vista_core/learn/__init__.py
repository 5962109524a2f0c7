"""Training: the FAST action tokenizer, the VISTA model, Stage 1 / Stage 2 / fine-tuning, checkpoints.

Data flow: LeRobot export + UMI-VQA shards -> :mod:`data` (samples, prompts, batches) ->
:mod:`model` (PaliGemma-style backbone + flow-matching expert) -> :mod:`stages` (objectives and
what is trainable) -> :mod:`trainer` (the loop) -> :mod:`checkpoint` (registry of versions).
"""
