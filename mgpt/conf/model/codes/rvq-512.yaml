# @package model.vq
# Residual VQ, EMA layers of 32 and 16 codes: 512 joint codes per step.
# Combines with any architecture preset (model/vq=tiny|base).
quantizer: rvq
codebook_size: 512
rvq_codebook_sizes: [32, 16]
