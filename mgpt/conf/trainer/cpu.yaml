# Tests and the quickstart: one process on the CPU.
accelerator: cpu
devices: 1
strategy: single
precision: 32-true
