# @package _global_
# The paper's large model (Table 14): Flan-T5-Large, batch 4 per GPU, pre-training 300K iterations
# at 2e-4, instruction tuning 400K at 1e-4. Give the checkpoint: model.lm.pretrained=/path/to/flan-t5-large.
defaults:
  - override /model/lm: flan-t5-large
  - override /model/vq: base
recipe:
  name: paper-large
  batch_size: 4
  instruct:
    max_steps: 400000
