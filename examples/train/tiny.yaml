# The tiny preset end to end, on a laptop CPU in minutes:
#   vista train example-data example-data                # synthetic LeRobot episodes + UMI-VQA
#   vista train stage1 --config examples/train/tiny.yaml  # VQA + FAST co-training
#   vista train stage2 --config examples/train/tiny.yaml  # flow-matching expert, frozen backbone
#   vista train finetune --config examples/train/tiny.yaml
# Paths are relative to the current directory; `--set data.lerobot=/other/export` overrides any key.
name: tiny
preset: tiny
registry: example-data/registry
data:
  lerobot: example-data/lerobot
  vqa: example-data/vqa
  action_ratio: 0.5
  cache_samples: true
batch_size: 8
seed: 0
device: cpu
checkpoint_every: 100
log_every: 25
optim:
  lr: 1.0e-3
  warmup_steps: 20
  min_lr_ratio: 0.1
stage1:
  steps: 300
stage2:
  steps: 300
  init_from: latest:stage1
finetune:
  steps: 100
  init_from: latest:stage2
  data:
    require_strict: false   # the example episodes are synthetic, not a strict per-robot export
  optim:
    lr: 3.0e-4
    warmup_steps: 10
