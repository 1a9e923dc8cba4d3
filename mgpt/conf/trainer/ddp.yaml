# Data parallel over every GPU of every node (SLURM / torchrun give devices and nodes).
accelerator: auto
devices: auto
num_nodes: 0
strategy: ddp
precision: auto
