# CPU-sized tokenizer for tests and the quickstart: the paper's structure and downsampling, far
# fewer channels and codes.
preset: tiny
width: 64
depth: 2
codebook_size: 128
code_dim: 64
