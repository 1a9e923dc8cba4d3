"""Motion tokenizer: 1-D conv VQ-VAE with an EMA codebook (see model.py for the public API)."""

from mgpt.vq.config import VQ_PRESETS, VQConfig, vq_config_from_preset
from mgpt.vq.errors import VQConfigError, VQError, VQInputError, VQStateError
from mgpt.vq.model import PAD_CODE, MotionVQVAE, codes_to_list, pad_codes
from mgpt.vq.quantizer import EMAVectorQuantizer

__all__ = [
    "PAD_CODE",
    "VQ_PRESETS",
    "EMAVectorQuantizer",
    "MotionVQVAE",
    "VQConfig",
    "VQConfigError",
    "VQError",
    "VQInputError",
    "VQStateError",
    "codes_to_list",
    "pad_codes",
    "vq_config_from_preset",
]
