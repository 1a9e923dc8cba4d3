# @package model.vq
# Finite scalar quantization, 8 x 5 x 5 x 5 = 1,000 grid codes (the FSQ paper's ~2^10 levels).
# Combines with any architecture preset (model/vq=tiny|base).
quantizer: fsq
codebook_size: 1000
fsq_levels: [8, 5, 5, 5]
