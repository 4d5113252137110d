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
from packaging.requirements import Requirement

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
    for dep in map(Requirement, declared):
        if dep.marker is not None and not dep.marker.evaluate():
            continue  # another platform's wheel (the lock is made on the Linux x86_64 machines CI uses)
        assert _canonical(dep.name) in pins, f"requirements.lock does not pin {dep.name} (run make lock)"
    assert pins["torch"] == "2.13.0"
    assert not [n for n in pins if n.startswith("nvidia-") or n == "triton"]
    assert _canonical(project["name"]) not in pins
    assert sorted(p.name for p in ROOT.rglob("constraints*.txt") if ".venv" not in p.parts) == []


def _dockerfile(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of a Dockerfile: comments dropped, continued lines joined."""
    lines = [l for l in text.splitlines() if not l.lstrip().startswith("#")]
    joined = re.sub(r"\\\n", " ", "\n".join(lines))
    return [(w[0].upper(), w[1].strip()) for l in joined.splitlines() if l.strip() for w in [l.split(None, 1) + [""]]]


def _pip_installs(text: str) -> list[tuple[str, list[str]]]:
    """(WORKDIR, words after `pip install`) of every pip install the image runs, in order."""
    workdir, found = "/", []
    for instruction, args in _dockerfile(text):
        if instruction == "WORKDIR":
            workdir = str(Path(workdir, args))
        elif instruction == "RUN":
            for command in re.split(r"&&|;|\|\|", args):
                words = shlex.split(command)
                if words[:2] == ["pip", "install"] or words[:4] == ["python", "-m", "pip", "install"]:
                    found.append((workdir, words[words.index("install") + 1:]))
    return found


def _copies(text: str) -> dict[str, str]:
    """{absolute destination: source} of every COPY."""
    workdir, found = "/", {}
    for instruction, args in _dockerfile(text):
        if instruction == "WORKDIR":
            workdir = str(Path(workdir, args))
        elif instruction == "COPY":
            *sources, dest = shlex.split(args)
            for src in sources:
                found[str(Path(workdir, dest))] = src
    return found


def test_image_installs_exactly_the_lock():
    """The image's pip installs, parsed from its RUN lines: pip itself, the CUDA build of the
    lock's torch, then `-r` the lock as COPYed in, then the project with --no-deps; nothing
    else is installed, so every package the image holds is the lock's."""
    text = (INFRA / "docker" / "Dockerfile").read_text()
    installs = _pip_installs(text)
    copies = _copies(text)
    assert [words for _, words in installs] == [
        ["--upgrade", "pip"],
        ["torch==" + _lock()["torch"], "--index-url", "https://download.pytorch.org/whl/cu128"],
        ["-r", "requirements.lock"],
        ["--no-deps", "-e", "."],
    ]
    lock_workdir = installs[2][0]
    assert copies[str(Path(lock_workdir, "requirements.lock"))] == "requirements.lock"  # the repository's lock
    steps = _dockerfile(text)
    copy_lock = next(k for k, (i, a) in enumerate(steps) if i == "COPY" and shlex.split(a)[0] == "requirements.lock")
    run_lock = next(k for k, (i, a) in enumerate(steps) if i == "RUN" and "-r requirements.lock" in a)
    assert copy_lock < run_lock  # the lock is in the image when pip reads it


def test_the_dockerfile_parser_sees_what_pip_would_run():
    """The parser on a small Dockerfile: comments, continuation lines, several commands per RUN."""
    text = ("FROM x\nWORKDIR /opt/a\n# RUN pip install commented\nCOPY requirements.lock lock.txt\n"
            "RUN pip install -r lock.txt \\\n    && pip install extra==1.0; echo done\n")
    assert _pip_installs(text) == [("/opt/a", ["-r", "lock.txt"]), ("/opt/a", ["extra==1.0"])]
    assert _copies(text) == {"/opt/a/lock.txt": "requirements.lock"}


def test_ci_runs_make_test():
    """CI is `make test` (whose locked install test_makefile.py checks with `make -n`)."""
    ci = [l for l in (ROOT / ".ci" / "run").read_text().splitlines() if l.strip() and not l.startswith("#")]
    assert ci[-1] == "exec make test"
