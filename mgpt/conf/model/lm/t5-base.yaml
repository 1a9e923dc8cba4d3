# T5 v1.0 base size of the MotionGPT paper (architecture: mgpt/lm/presets.py).
preset: t5-base
