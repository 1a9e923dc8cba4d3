# @package hydra.launcher
# One SLURM job per sweep point (submitit), 8 GPUs per node, one task per GPU; Lightning's
# SLURMEnvironment picks up ranks from srun. `mgpt-train -m ... hydra/launcher=slurm`.
defaults:
  - submitit_slurm
nodes: 1
tasks_per_node: 8
gpus_per_node: 8
cpus_per_task: 8
mem_gb: 256
timeout_min: 1440
signal_delay_s: 120  # SIGUSR1 this long before the time limit: save, then requeue
max_num_timeout: 20  # requeues allowed per job
partition: null
account: null
setup: []
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
