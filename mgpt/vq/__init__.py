"""Motion tokenizer: 1-D conv VQ-VAE with an EMA, FSQ or residual quantizer (public API: model.py;
its checkpoints, `tokenizer.json` beside the weights, are read and written by checkpoint.py)."""

from mgpt.vq.config import VQConfig, vq_config_from_preset
from mgpt.vq.errors import VQConfigError, VQError, VQInputError, VQStateError
from mgpt.vq.fsq import FiniteScalarQuantizer
from mgpt.vq.model import PAD_CODE, MotionVQVAE, build_quantizer, codes_to_list, pad_codes
from mgpt.vq.quantizer import EMAVectorQuantizer
from mgpt.vq.rvq import ResidualVectorQuantizer

__all__ = [
    "PAD_CODE",
    "EMAVectorQuantizer",
    "FiniteScalarQuantizer",
    "MotionVQVAE",
    "ResidualVectorQuantizer",
    "VQConfig",
    "VQConfigError",
    "VQError",
    "VQInputError",
    "VQStateError",
    "build_quantizer",
    "codes_to_list",
    "pad_codes",
    "vq_config_from_preset",
]
