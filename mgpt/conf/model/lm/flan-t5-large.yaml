# Flan-T5-Large architecture (T5 v1.1); give the checkpoint with model.lm.pretrained=/path/to/flan-t5-large.
preset: flan-t5-large
