#!/usr/bin/env bash
# Preprocessing on a SLURM allocation with Ray:   sbatch --nodes=4 infra/slurm/preprocess_ray.sbatch dataset=kubric dataset.root=/shared/kubric output_dir=/shared/shards
# `ray symmetric-run` (Ray >= 2.49) starts Ray on every node, runs the command on the head and
# stops Ray afterwards. The job resumes finished groups if it is run again.
#SBATCH --job-name=sm4rt-preprocess
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=32
#SBATCH --mem=0
#SBATCH --time=24:00:00
#SBATCH --output=slurm-%x-%j.out
set -euo pipefail
cd "${SLURM_SUBMIT_DIR:-.}"
head_node=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
srun ray symmetric-run --address "$head_node:6379" --min-nodes "$SLURM_NNODES" --num-cpus "$SLURM_CPUS_PER_TASK" -- \
  python -u -m pipeline.preprocess ray.address=auto "$@"
