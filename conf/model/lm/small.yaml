# T5 v1.0 small size of the MotionGPT paper (architecture in mgpt/lm/model.py PRESETS["small"]).
preset: small
