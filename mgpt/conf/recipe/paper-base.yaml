# @package _global_
# The paper's base model (Table 14): Flan-T5-Base, the K=512 tokenizer; its schedule (batch 16 per
# GPU, pre-training 300K iterations at 2e-4, instruction tuning 300K at 1e-4) is the default of
# RecipeConfig (mgpt/lm/stage_config.py). Give the checkpoint: model.lm.pretrained=/path/to/flan-t5-base.
defaults:
  - override /model/lm: flan-t5-base
  - override /model/vq: base
