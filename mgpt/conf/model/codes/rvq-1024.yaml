# @package model.vq
# Residual VQ, two EMA layers of 32 codes: 1,024 joint codes per step.
# Combines with any architecture preset (model/vq=tiny|base).
quantizer: rvq
codebook_size: 1024
rvq_codebook_sizes: [32, 32]
