# Flan-T5-Small architecture (T5 v1.1); give the checkpoint with model.lm.pretrained=/path/to/flan-t5-small.
preset: flan-t5-small
