# @package _global_
# Instruction tuning, paper schedule (base): lr 1e-4, 300K iterations, from a pre-trained LM.
stage: instruct
data:
  window: null
  batch_size: 16
optim:
  lr: 1.0e-4
  weight_decay: 0.01
  warmup_steps: 2000
trainer:
  max_steps: 300000
  val_every_steps: 10000
