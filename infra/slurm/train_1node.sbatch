#!/usr/bin/env bash
# One node, 8 GPUs:   sbatch infra/slurm/train_1node.sbatch curriculum=paper run_dir=/shared/runs/sm4rt da3_weights=/shared/weights/da3-giant.safetensors
# Extra arguments are Hydra overrides for `python -m train.run`. On preemption or the time limit
# (SIGUSR1 five minutes before) the job requeues itself and the trainer resumes from run_dir.
#SBATCH --job-name=sm4rt-train
#SBATCH --nodes=1
#SBATCH --ntasks-per-node=1
#SBATCH --gpus-per-node=8
#SBATCH --cpus-per-task=64
#SBATCH --mem=0
#SBATCH --time=48:00:00
#SBATCH --requeue
#SBATCH --signal=B:USR1@300
#SBATCH --output=slurm-%x-%j.out
set -euo pipefail
cd "${SLURM_SUBMIT_DIR:-.}"
trap 'echo "SIGUSR1: requeue"; scontrol requeue "$SLURM_JOB_ID"' USR1
NNODES=1 NPROC_PER_NODE=8 srun --kill-on-bad-exit=1 infra/torchrun_train.sh "$@" &
wait $! || wait $!   # wait again: the trap interrupts the first wait
