"""Cluster files are parsed and checked: every entry point and config they name exists and
their Hydra overrides compose (`--cfg job`), scripts are valid bash, the image installs every
dependency the project declares."""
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


def test_image_installs_every_declared_dependency():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    dockerfile = (INFRA / "docker" / "Dockerfile").read_text().lower()
    pinned = {line.split("==")[0].lower() for line in (INFRA / "docker" / "constraints.txt").read_text().splitlines()
              if "==" in line}
    for dep in project["dependencies"] + project["optional-dependencies"]["dev"]:
        name = re.split(r"[<>=\[ ]", dep, maxsplit=1)[0].lower()
        assert name in dockerfile, f"Dockerfile does not install {name}"
        assert name == "torch" or name in pinned, f"constraints.txt does not pin {name}"
