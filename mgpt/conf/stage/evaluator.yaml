# @package _global_
# Text-motion evaluator (Guo et al.), trained contrastively on whole motions.
stage: evaluator
data:
  window: null
  batch_size: 32
optim:
  lr: 1.0e-4
  warmup_steps: 500
trainer:
  max_steps: 30000
  val_every_steps: 2000
