#!/usr/bin/env bash
# The one torchrun command line every launcher uses (SLURM, Kubernetes, plain machines):
#   NNODES=2 NPROC_PER_NODE=8 RDZV_ENDPOINT=host0:29500 RDZV_ID=job42 infra/torchrun_train.sh [hydra overrides]
# Each node runs it once; c10d rendezvous at RDZV_ENDPOINT. With NNODES=1 it is --standalone.
# The trainer resumes from the last checkpoint in run_dir, so rerunning the same command
# (a SLURM requeue, a restarted pod) continues where the run stopped.
set -euo pipefail
NNODES=${NNODES:-1}
NPROC_PER_NODE=${NPROC_PER_NODE:-8}
if [ "$NNODES" -eq 1 ] && [ -z "${RDZV_ENDPOINT:-}" ]; then
  exec torchrun --standalone --nproc-per-node="$NPROC_PER_NODE" -m train.run "$@"
fi
exec torchrun --nnodes="$NNODES" --nproc-per-node="$NPROC_PER_NODE" \
  --rdzv-backend=c10d --rdzv-endpoint="${RDZV_ENDPOINT:?set RDZV_ENDPOINT=host:port}" \
  --rdzv-id="${RDZV_ID:-sm4rt}" --max-restarts="${MAX_RESTARTS:-0}" \
  -m train.run "$@"
