# The paper's motion tokenizer (same values as mgpt.vq.config.VQ_PRESETS["base"]).
preset: base
width: 512
depth: 3
dilation_growth: 3
down_t: 2
codebook_size: 512
code_dim: 512
