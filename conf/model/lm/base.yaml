# T5 v1.0 base size of the MotionGPT paper (architecture in mgpt/lm/model.py PRESETS["base"]).
preset: base
