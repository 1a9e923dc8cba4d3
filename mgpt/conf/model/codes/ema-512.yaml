# @package model.vq
# One EMA codebook of 512 codes (the paper's tokenizer).
# Same values as mgpt.vq.config.CODE_PRESETS['ema-512']; combines with any architecture
# preset (model/vq=tiny|base).
quantizer: ema
codebook_size: 512
