# @package hydra.launcher
# Sweep points as local background processes (submitit_local), e.g. a K sweep on one machine.
defaults:
  - submitit_local
nodes: 1
tasks_per_node: 1
gpus_per_node: 0
cpus_per_task: 1
timeout_min: 600
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
