"""mgpt: MotionGPT-style motion-language models (motion tokenizer + T5), trained at cluster scale."""

__version__ = "0.1.0"
