# CPU-sized tokenizer for tests and the quickstart (same values as VQ_PRESETS["tiny"]).
preset: tiny
width: 64
depth: 2
dilation_growth: 3
down_t: 2
codebook_size: 128
code_dim: 64
