# @package model.vq
# One EMA codebook of 512 codes (the paper's tokenizer).
# Combines with any architecture preset (model/vq=tiny|base).
quantizer: ema
codebook_size: 512
