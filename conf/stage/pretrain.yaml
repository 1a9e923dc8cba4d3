# @package _global_
# LM pre-training, paper schedule (base): lr 2e-4, batch 16, 300K iterations.
stage: pretrain
data:
  window: null
  batch_size: 16
optim:
  lr: 2.0e-4
  weight_decay: 0.01
  warmup_steps: 2000
trainer:
  max_steps: 300000
  val_every_steps: 10000
