# @package hydra.launcher
# SLURM through Hydra's submitit launcher (`pip install -e ".[slurm]"`):
#   python -m train.run -m hydra/launcher=sm4rt_slurm hydra.launcher.partition=gpu curriculum=paper run_dir=/shared/runs/sm4rt
# One SLURM task per GPU; train/distributed.py derives the DDP environment from SLURM's variables.
# On preemption or timeout submitit requeues the job (max_num_timeout times) and the trainer
# resumes from the last checkpoint in run_dir.
defaults:
  - submitit_slurm

nodes: 1
tasks_per_node: 8
gpus_per_node: 8
cpus_per_task: 8
mem_gb: 480
timeout_min: 2880
max_num_timeout: 20
partition: null
setup:
  - export OMP_NUM_THREADS=8
