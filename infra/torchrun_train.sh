#!/usr/bin/env bash
# The one torchrun command line every launcher uses (SLURM, Kubernetes, plain machines):
#   NNODES=2 NPROC_PER_NODE=8 RDZV_ENDPOINT=host0:29500 RDZV_ID=job42 infra/torchrun_train.sh [hydra overrides]
# Each node runs it once; c10d rendezvous at RDZV_ENDPOINT. With NNODES=1 it is --standalone.
# The trainer resumes from the last checkpoint in run_dir, so rerunning the same command
# (a SLURM requeue, a restarted pod) continues where the run stopped.
set -euo pipefail
NNODES=${NNODES:-1}
NPROC_PER_NODE=${NPROC_PER_NODE:-8}
fail() { echo "error: $*" >&2; exit 2; }  # one line, before torchrun starts anything
[[ "$NNODES" =~ ^[1-9][0-9]*$ ]] || fail "NNODES=$NNODES is not a node count; pass NNODES=1 (one machine) or NNODES=N"
[[ "$NPROC_PER_NODE" =~ ^[1-9][0-9]*$ ]] || fail "NPROC_PER_NODE=$NPROC_PER_NODE is not a process count; pass NPROC_PER_NODE=<GPUs per node>"
if [ "$NNODES" -eq 1 ] && [ -z "${RDZV_ENDPOINT:-}" ]; then
  exec torchrun --standalone --nproc-per-node="$NPROC_PER_NODE" -m train.run "$@"
fi
[ -n "${RDZV_ENDPOINT:-}" ] || fail "NNODES=$NNODES needs a rendezvous: pass RDZV_ENDPOINT=host:port (the first node, the same on every node, e.g. RDZV_ENDPOINT=node0:29500), or NNODES=1 for one machine"
[[ "$RDZV_ENDPOINT" =~ ^.+:[0-9]+$ ]] || fail "RDZV_ENDPOINT=$RDZV_ENDPOINT is not host:port; pass e.g. RDZV_ENDPOINT=node0:29500"
exec torchrun --nnodes="$NNODES" --nproc-per-node="$NPROC_PER_NODE" \
  --rdzv-backend=c10d --rdzv-endpoint="$RDZV_ENDPOINT" \
  --rdzv-id="${RDZV_ID:-sm4rt}" --max-restarts="${MAX_RESTARTS:-0}" \
  -m train.run "$@"
