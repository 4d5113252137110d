"""The README's quick start, word for word: the main job on the built-in sample, then inspect."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline import shards

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow  # the README's main job on the built-in sample: ~36 CPU-s
def test_main_job_on_the_builtin_sample(tmp_path):
    env = {**os.environ, "RAY_AUTH_MODE": "disabled"}
    # The README runs it from the checkout with no arguments; only the output folder moves here.
    proc = subprocess.run([sys.executable, "-m", "pipeline.preprocess", "dataset=kubric", f"output_dir={tmp_path}"],
                          cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "using the built-in kubric sample" in proc.stdout
    assert f"output: {tmp_path / 'kubric'}" in proc.stdout
    manifest = json.loads((tmp_path / "kubric" / "manifest.json").read_text())
    assert manifest["totals"] == {**manifest["totals"], "scenes": 5, "written": 5, "failed": 0, "samples": 5}
    sample = next(shards.iter_samples(tmp_path / "kubric" / "validation"))
    assert sample["rgb"].shape == (24, 518, 518, 3)
    assert np.isfinite(shards.dense_tracks(sample)).all()

    picture = tmp_path / "look.png"
    proc = subprocess.run([sys.executable, "-m", "pipeline.inspect", str(tmp_path / "kubric"), "--out", str(picture)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "5 written, 0 filtered, 0 failed" in proc.stdout and picture.stat().st_size > 10_000
