# The paper's motion tokenizer (the VQConfig defaults): width 512, 3 dilated residual blocks per
# level, x4 downsampling, K = 512 codes of dimension 512.
preset: base
