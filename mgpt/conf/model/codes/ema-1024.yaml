# @package model.vq
# One EMA codebook of 1,024 codes.
# Combines with any architecture preset (model/vq=tiny|base).
quantizer: ema
codebook_size: 1024
