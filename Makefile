# Two commands on a fresh machine (README, quick start):
#   make run    .venv (made with $(PYTHON) if missing) + locked install, then the preprocessing job on the built-in sample
#   make test   the same environment, then the test suite (what .ci/run calls; PYTEST_ARGS=tests/test_x.py for a part)
#   make lock   re-resolve requirements.lock from pyproject.toml in a throw-away venv
# GPU machine: make run TORCH_INDEX=https://download.pytorch.org/whl/cu128 (the CUDA build of the same torch).

PYTHON ?= python3
VENV ?= .venv
TORCH_VERSION ?= 2.13.0
TORCH_INDEX ?=
PYTEST_ARGS ?=
LOCK := requirements.lock
EXTRAS := dev
# The lock covers every extra of pyproject.toml (read when `make lock` runs).
LOCK_EXTRAS ?= $(shell $(PYTHON) -c 'import tomllib; print(",".join(tomllib.load(open("pyproject.toml", "rb"))["project"]["optional-dependencies"]))')
# Inside the venv: reinstall only when the lock or pyproject.toml is newer than this file.
STAMP := $(VENV)/.installed
PY := $(VENV)/bin/python
PIP := $(PY) -m pip --disable-pip-version-check
# What `. .venv/bin/activate` does, for the commands' own subprocesses (torchrun, ray in the tests).
IN_VENV := PATH="$(CURDIR)/$(VENV)/bin:$$PATH" VIRTUAL_ENV="$(CURDIR)/$(VENV)"

.PHONY: run test install lock

run: $(STAMP)
	$(IN_VENV) $(PY) -m pipeline.preprocess dataset=kubric

test: $(STAMP)
	@status=0; $(IN_VENV) $(PY) -m pytest -q $(PYTEST_ARGS) || status=$$?; \
	if [ $$status -eq 5 ]; then echo "make test: no tests ran" >&2; exit 1; fi; exit $$status

install: $(STAMP)

$(PY):
	$(PYTHON) -m venv $(VENV)

# torch first, on its own: with TORCH_INDEX it comes from that index (the CUDA build), otherwise
# from the lock's pin (the CPU build here). Everything else is constrained by the lock.
$(STAMP): $(LOCK) pyproject.toml | $(PY)
	$(PIP) install -q $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX),-c $(LOCK)) torch==$(TORCH_VERSION)
	$(PIP) install -q -c $(LOCK) -e ".[$(EXTRAS)]"
	@touch $@
	@echo "installed into $(VENV) (from $(LOCK)); activate with: . $(VENV)/bin/activate"

# A fresh resolution of pyproject.toml (newest versions it allows) with the CPU torch, frozen.
# The project itself, pip and setuptools are left out; torch is pinned without its local
# label (+cpu), so the same line admits the CUDA build; CUDA packages are never pulled in.
lock:
	@set -e; tmp=$$(mktemp -d); trap 'rm -rf "$$tmp"' EXIT; \
	$(PYTHON) -m venv "$$tmp/venv"; \
	"$$tmp/venv/bin/python" -m pip install -q --disable-pip-version-check \
	    $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) torch==$(TORCH_VERSION); \
	"$$tmp/venv/bin/python" -m pip install -q --disable-pip-version-check ".[$(LOCK_EXTRAS)]"; \
	{ echo "# The one lock of this repository (make run/test, .ci/run, infra/docker/Dockerfile)."; \
	  echo "# Regenerate with: make lock   (resolves pyproject.toml afresh with $(PYTHON) = $$("$$tmp/venv/bin/python" -V | cut -d' ' -f2), CPU torch)"; \
	  "$$tmp/venv/bin/python" -m pip freeze --disable-pip-version-check --exclude sm4rt-platform \
	    | sed -E 's/^(torch==[^+]+)\+.*/\1/'; } > "$$tmp/lock"; \
	if grep -iE '^(nvidia-|triton==)' "$$tmp/lock"; then echo "make lock: CUDA packages resolved, see above" >&2; exit 1; fi; \
	grep -q '^torch==$(TORCH_VERSION)$$' "$$tmp/lock"; \
	mv "$$tmp/lock" $(LOCK); echo "wrote $(LOCK) ($$(grep -vc '^#' $(LOCK)) packages)"
