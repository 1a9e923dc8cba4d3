# @package _global_
# Instruction tuning from a pre-trained LM with the recipe's schedule (default paper-base: lr 1e-4,
# batch 16 per GPU, 300K iterations; recipe=paper-small|paper-large for the other sizes of Table 14).
stage: instruct
data:
  window: null
  batch_size: ${recipe.batch_size}
  batch_per_device: true
  # Batches of similar lengths from pools of 16 (mgpt.data.length_pool): about half the padding;
  # the tiny LM's steps 1.7 to 2.1x faster on CPU in benchmarks/bench_length_pool.py, the LM stages
  # of launch/real_mocap.sh 1.4x (1 = batches in stream order).
  length_pool_batches: 16
optim:
  lr: ${recipe.instruct.lr}
  weight_decay: 0.01
  warmup_steps: 2000
trainer:
  max_steps: ${recipe.instruct.max_steps}
  val_every_steps: 10000
