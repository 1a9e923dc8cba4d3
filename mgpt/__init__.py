"""mgpt: MotionGPT-style motion-language models (motion tokenizer + T5), trained at cluster scale."""

__version__ = "0.1.0"


def __getattr__(name: str):
    # `from mgpt import MotionGPT` without importing torch for every `import mgpt` (PEP 562).
    if name == "MotionGPT":
        from mgpt.bundle.pipeline import MotionGPT  # PEP 562: `import mgpt` stays light

        return MotionGPT
    raise AttributeError(f"module 'mgpt' has no attribute {name!r}")
