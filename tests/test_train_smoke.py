"""The README's smoke command: `python -m train.run curriculum=smoke`, end to end in a subprocess."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _run(*args):
    return subprocess.run([sys.executable, "-m", "train.run", "curriculum=smoke", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow  # the whole smoke curriculum in a subprocess: ~66 CPU-s
def test_smoke_curriculum_command(tmp_path):
    args = (f"data.root={tmp_path / 'shards'}", f"run_dir={tmp_path / 'run'}")
    proc = _run(*args)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert sorted(p.name for p in (tmp_path / "shards" / "kubric" / "train").glob("*.tar"))  # made on first use
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines] == list(range(1, 17))
    assert [x["stage"] for x in lines] == ["I"] * 8 + ["II"] * 4 + ["III"] * 4
    assert all(isinstance(x["loss"], float) for x in lines)
    assert {"dense_fg", "dense_bg", "entropy", "pseudo", "singular"} <= set(lines[0])
    assert {"depth", "camera", "scale"} <= set(lines[-1]) and "dense_fg" not in lines[-1]
    val = [json.loads(x) for x in (tmp_path / "run" / "val.jsonl").read_text().splitlines()]
    assert [v["stage"] for v in val] == ["I", "II", "III"] and all(v["epe"] > 0 for v in val)
    ckpts = {p.name for p in (tmp_path / "run" / "checkpoints").iterdir()}
    assert {"stage-I.safetensors", "stage-II.safetensors", "stage-III.safetensors", "step-00000016.pt"} <= ckpts
    # The same command again finds the finished run and does nothing more.
    again = _run(*args)
    assert again.returncode == 0 and "resuming from" in again.stdout and "done: step 16/16" in again.stdout
    assert len((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()) == 16
