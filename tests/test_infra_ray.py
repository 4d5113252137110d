"""Preprocessing through `ray job submit` on a Ray head started by the test (as on a cluster)."""
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from pipeline import shards

ROOT = Path(__file__).resolve().parent.parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ray_head(tmp_path):
    env = {**os.environ, "RAY_AUTH_MODE": "disabled", "RAY_USAGE_STATS_ENABLED": "0"}
    gcs, dash = _free_port(), _free_port()
    # Every port explicit: another Ray on this machine (the session's local one) holds the defaults.
    ports = [f"--{name}={_free_port()}" for name in (
        "dashboard-agent-listen-port", "dashboard-agent-grpc-port", "metrics-export-port",
        "runtime-env-agent-port", "node-manager-port", "object-manager-port", "ray-client-server-port")]
    # --block keeps the head in this process group, so the test stops exactly this cluster
    # (`ray stop` would stop every Ray on the machine).
    head = subprocess.Popen(
        [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", f"--port={gcs}",
         "--num-cpus=2", "--include-dashboard=true", "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}",
         f"--object-store-memory={200 * 2**20}", "--disable-usage-stats", *ports],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"http://127.0.0.1:{dash}"
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            urllib.request.urlopen(f"{url}/api/version", timeout=2)
            break
        except OSError:
            if head.poll() is not None:
                raise RuntimeError("ray head exited at start-up")
            time.sleep(1)
    else:
        raise RuntimeError("ray dashboard did not come up")
    yield url, env
    os.killpg(head.pid, signal.SIGTERM)
    try:
        head.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(head.pid, signal.SIGKILL)


@pytest.mark.slow  # a Ray head, a job submitted to it, the preprocessing on the sample
def test_ray_job_submit_runs_the_preprocessing(ray_head, tmp_path):
    url, env = ray_head
    out = tmp_path / "shards"
    cmd = ["ray", "job", "submit", "--address", url, "--working-dir", str(ROOT), "--",
           "python", "-m", "pipeline.preprocess", f"output_dir={out}", "ray.address=auto", "num_workers=2",
           "resolution.long_side=112", "dataset.sample.splits={train:2,validation:1}", "progress=false"]
    deadline = time.time() + 90
    while True:  # the head's job agent comes up a few seconds after the dashboard
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)
        if "No available agent" not in proc.stdout + proc.stderr or time.time() > deadline:
            break
        time.sleep(3)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "succeeded" in proc.stdout
    manifest = json.loads((out / "kubric" / "manifest.json").read_text())
    assert manifest["totals"]["written"] == 3 and manifest["totals"]["failed"] == 0
    samples = list(shards.iter_samples(out / "kubric"))
    assert len(samples) == 3 and samples[0]["rgb"].shape[1:3] == (112, 112)
