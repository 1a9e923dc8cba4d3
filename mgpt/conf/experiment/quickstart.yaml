# @package _global_
# The tiny CPU twin of launch/pipeline.sh (used by launch/quickstart.sh): tiny presets, one CPU
# process, short warm-ups. Each stage's length and batch are set on its line in the script.
defaults:
  - override /model/vq: tiny
  - override /model/lm: tiny
  - override /model/evaluator: tiny
  - override /trainer: cpu
data:
  num_workers: 0
trainer:
  log_every_steps: 25
  checkpoint_every_steps: 1000
  keep_last_checkpoints: 1
optim:
  warmup_steps: 50
