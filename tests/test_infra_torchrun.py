"""torchrun with two "nodes" on localhost (c10d rendezvous, gloo) through the same launcher the
multi-node SLURM script and the PyTorchJob use (infra/torchrun_train.sh)."""
import json
import os
import socket
import subprocess
from pathlib import Path

import torch

from .test_train_support import sample_shards

ROOT = Path(__file__).resolve().parent.parent


def test_two_node_c10d_smoke_training(tmp_path_factory, tmp_path):
    root = sample_shards(tmp_path_factory)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    run_dir = tmp_path / "run"
    overrides = ["curriculum=smoke", "stage=I", f"data.root={root}", f"run_dir={run_dir}", "trainer.max_steps=2",
                 "validation.enabled=false", "trainer.threads=1"]
    env = {**os.environ, "NNODES": "2", "NPROC_PER_NODE": "1", "RDZV_ENDPOINT": f"127.0.0.1:{port}",
           "RDZV_ID": "infra-test", "OMP_NUM_THREADS": "1"}
    nodes = [subprocess.Popen(["bash", str(ROOT / "infra" / "torchrun_train.sh"), *overrides], cwd=ROOT, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    outputs = [n.communicate(timeout=400)[0] for n in nodes]
    assert [n.returncode for n in nodes] == [0, 0], "\n".join(o[-3000:] for o in outputs)
    steps = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [s["step"] for s in steps] == [1, 2] and all(s["stage"] == "I" for s in steps)
    assert all(s["loss"] == s["loss"] for s in steps)  # finite, logged once (rank 0 only)
    ckpt = sorted((run_dir / "checkpoints").glob("step-*.pt"))[-1]
    state = torch.load(ckpt, map_location="cpu", weights_only=True)
    assert state["data_position"]["world_size"] == 2  # both "nodes" joined one process group
