# @package _global_
# The paper's small model (Table 14): Flan-T5-Small, batch 64 per GPU, pre-training 300K iterations
# at 2e-4, instruction tuning 200K at 1e-4. Give the checkpoint: model.lm.pretrained=/path/to/flan-t5-small.
defaults:
  - override /model/lm: flan-t5-small
  - override /model/vq: base
recipe:
  name: paper-small
  batch_size: 64
  instruct:
    max_steps: 200000
