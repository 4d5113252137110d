#!/usr/bin/env bash
# Several nodes, 8 GPUs each:   sbatch --nodes=4 infra/slurm/train_multinode.sbatch curriculum=paper run_dir=/shared/runs/sm4rt da3_weights=/shared/weights/da3-giant.safetensors
# One torchrun per node (srun, one task per node), c10d rendezvous on the first node of the
# allocation. run_dir must be on storage all nodes share. Requeue and resume as in train_1node.sbatch.
#SBATCH --job-name=sm4rt-train
#SBATCH --nodes=2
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
head_node=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
export NNODES=$SLURM_NNODES NPROC_PER_NODE=8 RDZV_ENDPOINT="$head_node:29500" RDZV_ID="$SLURM_JOB_ID"
srun --kill-on-bad-exit=1 infra/torchrun_train.sh "$@" &
wait $! || wait $!
