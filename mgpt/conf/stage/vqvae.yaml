# @package _global_
# Motion tokenizer, the MotionGPT paper's tokenizer schedule: lr 1e-4, batch 256, 150K iterations, 64-frame windows.
stage: vqvae
data:
  window: 64
  batch_size: 256
optim:
  lr: 1.0e-4
  weight_decay: 0.0
  warmup_steps: 1000
trainer:
  max_steps: 150000
  val_every_steps: 5000
