# T5 v1.0 large size of the MotionGPT paper (architecture in mgpt/lm/model.py PRESETS["large"]).
preset: large
