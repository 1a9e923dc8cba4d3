# FSDP2: weights, gradients and optimizer state sharded over all ranks; each block listed in
# fsdp_wrap is sharded on its own (T5Block for the LM).
accelerator: auto
devices: auto
num_nodes: 0
strategy: fsdp
fsdp_wrap: [T5Block]
precision: auto
