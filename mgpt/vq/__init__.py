"""Motion tokenizer: 1-D conv VQ-VAE with an EMA, FSQ or residual quantizer (public API: model.py;
its checkpoints, `tokenizer.json` beside the weights, are read and written by checkpoint.py).

The names below are imported on first use (PEP 562), so that reading a config
(`mgpt.vq.config`, e.g. for `mgpt-train --help`) does not import torch.
"""

from importlib import import_module

_EXPORTS = {
    "PAD_CODE": "mgpt.vq.model",
    "EMAVectorQuantizer": "mgpt.vq.quantizer",
    "FiniteScalarQuantizer": "mgpt.vq.fsq",
    "MotionVQVAE": "mgpt.vq.model",
    "ResidualVectorQuantizer": "mgpt.vq.rvq",
    "VQConfig": "mgpt.vq.config",
    "VQConfigError": "mgpt.vq.errors",
    "VQError": "mgpt.vq.errors",
    "VQInputError": "mgpt.vq.errors",
    "VQStateError": "mgpt.vq.errors",
    "build_quantizer": "mgpt.vq.model",
    "codes_to_list": "mgpt.vq.model",
    "pad_codes": "mgpt.vq.model",
    "vq_config_from_preset": "mgpt.vq.config",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'mgpt.vq' has no attribute {name!r}")
