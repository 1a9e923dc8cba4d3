# @package model.vq
# Finite scalar quantization, 8 x 8 x 8 = 512 grid codes.
# Same values as mgpt.vq.config.CODE_PRESETS['fsq-512']; combines with any architecture
# preset (model/vq=tiny|base).
quantizer: fsq
codebook_size: 512
fsq_levels: [8, 8, 8]
