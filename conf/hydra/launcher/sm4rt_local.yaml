# @package hydra.launcher
# The submitit route on this machine (a dry run of sm4rt_slurm without SLURM):
#   python -m train.run -m hydra/launcher=sm4rt_local curriculum=smoke
defaults:
  - submitit_local

tasks_per_node: 1
gpus_per_node: 0
cpus_per_task: 2
timeout_min: 60
