"""Cluster files are parsed and checked: every entry point and config they name exists and
their Hydra overrides compose (`--cfg job`), scripts are valid bash, the one lock pins every
dependency the project declares and the image, CI and `make` install from it."""
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
INFRA = ROOT / "infra"
MODULES = {"pipeline.preprocess", "train.run"}


def _compose(module: str, overrides: list[str]) -> str:
    proc = subprocess.run([sys.executable, "-m", module, *overrides, "--cfg", "job"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"{module} {overrides}: {proc.stderr[-2000:]}"
    return proc.stdout


def _commands(text: str):
    """(module, overrides) of every `python -m ...` or `infra/torchrun_train.sh ...` in a text."""
    for line in re.split(r"[\n;&|]+", text.replace("\\\n", " ")):
        if "-m " not in line and "torchrun_train.sh" not in line:
            continue  # other shell lines (traps, exports) are not commands of ours
        words = shlex.split(line, comments=True)
        for i, w in enumerate(words):
            if w == "-m" and i + 1 < len(words) and words[i + 1] in MODULES:
                yield words[i + 1], [x for x in words[i + 2:] if "=" in x and not x.startswith("$")]
            elif w.endswith("torchrun_train.sh"):
                yield "train.run", [x for x in words[i + 1:] if "=" in x and not x.startswith("$")]


def _yaml_strings(node):
    if isinstance(node, dict):
        for v in node.values():
            yield from _yaml_strings(v)
    elif isinstance(node, list):
        for v in node:
            yield from _yaml_strings(v)
    elif isinstance(node, str):
        yield node


@pytest.mark.parametrize("path", sorted(INFRA.rglob("*.yaml")), ids=lambda p: str(p.relative_to(INFRA)))
def test_manifests_parse_and_their_commands_compose(path):
    docs = list(yaml.safe_load_all(path.read_text()))
    assert docs and all(isinstance(d, dict) for d in docs)
    found = [c for d in docs for s in _yaml_strings(d) for c in _commands(s)]
    found += list(_commands("\n".join(l.lstrip("# ") for l in path.read_text().splitlines() if "python -m" in l)))
    assert found, f"{path.name} names no entry point"
    for module, overrides in found:
        _compose(module, overrides)


SCRIPTS = sorted(list(INFRA.rglob("*.sbatch")) + list(INFRA.rglob("*.sh")))


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: str(p.relative_to(INFRA)))
def test_scripts_are_valid_bash_and_name_real_entry_points(path):
    subprocess.run(["bash", "-n", str(path)], check=True)
    text = path.read_text()
    for ref in re.findall(r"infra/[\w/.-]+\.sh", text):
        target = ROOT / ref
        assert target.exists() and target.stat().st_mode & 0o111, ref
    if path.suffix == ".sbatch":
        assert "#SBATCH" in text
        if "train" in path.name:
            assert "#SBATCH --requeue" in text and "scontrol requeue" in text
    for module, overrides in _commands(text):
        _compose(module, overrides)


def test_train_launcher_help_resolves():
    for module in sorted(MODULES):
        _compose(module, [])


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()  # PEP 503: PyYAML == pyyaml, typing_extensions == typing-extensions


def _lock() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, sep, version = line.partition("==")
            assert sep and version and " " not in line, f"requirements.lock: not an exact pin: {line!r}"
            pins[_canonical(name)] = version
    return pins


def test_one_lock_pins_every_declared_dependency():
    """requirements.lock is complete for the project with all extras, pins the torch the README
    names (without a +cpu label, so the CUDA build satisfies it too), pulls no CUDA wheels and
    leaves the project itself out; no second constraints file exists."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = _lock()
    declared = project["dependencies"] + [d for extra in project["optional-dependencies"].values() for d in extra]
    for dep in declared:
        name = _canonical(re.split(r"[<>=\[ ;]", dep, maxsplit=1)[0])
        assert name in pins, f"requirements.lock does not pin {name} (run make lock)"
    assert pins["torch"] == "2.13.0"
    assert not [n for n in pins if n.startswith("nvidia-") or n == "triton"]
    assert _canonical(project["name"]) not in pins
    assert sorted(p.name for p in ROOT.rglob("constraints*.txt") if ".venv" not in p.parts) == []


def test_image_ci_and_make_install_from_the_lock():
    dockerfile = (INFRA / "docker" / "Dockerfile").read_text()
    assert "COPY requirements.lock" in dockerfile and "pip install -r requirements.lock" in dockerfile
    assert "torch==" + _lock()["torch"] in dockerfile
    makefile = (ROOT / "Makefile").read_text()
    assert "-c $(LOCK)" in makefile and "LOCK := requirements.lock" in makefile
    ci = [l for l in (ROOT / ".ci" / "run").read_text().splitlines() if l.strip() and not l.startswith("#")]
    assert ci[-1] == "exec make test"
