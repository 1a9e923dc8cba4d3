# @package model.vq
# One EMA codebook of 1,024 codes.
# Same values as mgpt.vq.config.CODE_PRESETS['ema-1024']; combines with any architecture
# preset (model/vq=tiny|base).
quantizer: ema
codebook_size: 1024
