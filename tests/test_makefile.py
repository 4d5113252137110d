"""The Makefile's two commands: the locked install runs once and again only when requirements.lock
or pyproject.toml changed; `make test` fails when no test ran. Checked with `make -n` and a
stand-in interpreter, so nothing is installed."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="no make on this machine")


@pytest.fixture
def tree(tmp_path):
    for name in ("Makefile", "pyproject.toml", "requirements.lock"):
        shutil.copy(ROOT / name, tmp_path / name)
    python = tmp_path / ".venv" / "bin" / "python"
    python.parent.mkdir(parents=True)
    python.write_text("#!/bin/sh\necho \"python $* (PATH ${PATH%%:*})\" >> \"$(dirname \"$0\")/../calls\"\n"
                      "exit ${FAKE_STATUS:-0}\n")
    python.chmod(0o755)
    return tmp_path


def make(tree, *args, **env):
    return subprocess.run(["make", "--no-print-directory", *args], cwd=tree, capture_output=True, text=True,
                          timeout=60, env={**os.environ, **env})


def _age(path: Path, seconds: int) -> None:
    t = path.stat().st_mtime - seconds
    os.utime(path, (t, t))


def test_install_once_then_only_when_the_lock_or_pyproject_changes(tree):
    plan = make(tree, "-n", "run").stdout
    assert "-m venv" not in plan  # .venv exists
    assert "pip --disable-pip-version-check install -q -c requirements.lock torch==2.13.0" in plan
    assert 'install -q -c requirements.lock -e ".[dev]"' in plan
    assert plan.rstrip().endswith(".venv/bin/python -m pipeline.preprocess dataset=kubric")
    assert f'PATH="{tree}/.venv/bin:$PATH"' in plan.splitlines()[-1]  # the job's subprocesses see the venv
    gpu = make(tree, "-n", "install", "TORCH_INDEX=https://download.pytorch.org/whl/cu128").stdout
    assert "install -q --index-url https://download.pytorch.org/whl/cu128 torch==2.13.0" in gpu

    assert make(tree, "install").returncode == 0  # the stand-in "installs"; the stamp is written
    for name in ("requirements.lock", "pyproject.toml"):
        _age(tree / name, 10)
    second = make(tree, "-n", "run").stdout
    assert " -m pip " not in second and "pipeline.preprocess" in second
    for name in ("requirements.lock", "pyproject.toml"):
        (tree / name).touch()
        assert "-c requirements.lock -e" in make(tree, "-n", "run").stdout, name
        _age(tree / name, 10)
    shutil.rmtree(tree / ".venv")
    assert make(tree, "-n", "run").stdout.startswith("python3 -m venv .venv")


@pytest.mark.parametrize("status, message", [(0, None), (1, None), (5, "make test: no tests ran")])
def test_make_test_runs_pytest_and_fails_when_no_test_ran(tree, status, message):
    (tree / ".venv" / ".installed").touch()
    proc = make(tree, "test", FAKE_STATUS=str(status))
    # the venv's bin first on PATH, as after `activate`: the tests start torchrun and ray from it
    assert (tree / ".venv" / "calls").read_text() == f"python -m pytest -q (PATH {tree}/.venv/bin)\n"
    assert (proc.returncode == 0) == (status == 0)
    assert (message in proc.stderr) if message else ("no tests ran" not in proc.stderr)
