# @package model.vq
# Finite scalar quantization, 8 x 8 x 8 = 512 grid codes.
# Combines with any architecture preset (model/vq=tiny|base).
quantizer: fsq
codebook_size: 512
fsq_levels: [8, 8, 8]
