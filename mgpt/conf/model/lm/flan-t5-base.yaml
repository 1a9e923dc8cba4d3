# Flan-T5-Base architecture (T5 v1.1); give the checkpoint with model.lm.pretrained=/path/to/flan-t5-base.
preset: flan-t5-base
