# kerchief — set-up is `make demo` and `make test` on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
PIP     = $(PY) -m pip
# Any torch 2.x from 2.5 works. pip takes it from its configured indexes; for the CPU build on a
# machine with PyPI only, pass TORCH_INDEX=https://download.pytorch.org/whl/cpu (README, Set-up).
TORCH_SPEC  ?= torch>=2.5,<3
TORCH_INDEX ?=
STAMP   = $(VENV)/.kerchief-installed
# lerobot (for the export compatibility and training tests) needs Python >= 3.12 and its own
# torch; the training extra brings lerobot-train. TORCH_INDEX applies there too (CPU wheels).
LEROBOT_VENV   ?= .venv-lerobot
LEROBOT_VERSION = 0.7.1
LEROBOT_SPEC    = lerobot[dataset,training]==$(LEROBOT_VERSION)
LEROBOT_TORCH   = "torch>=2.7,<2.16" "torchvision>=0.22,<0.30"
# .ci/find-python312 looks on PATH and in pyenv; empty when none is found: that test then skips.
ifeq ($(origin LEROBOT_PYTHON),undefined)
LEROBOT_PYTHON := $(shell sh .ci/find-python312)
endif
# named after the version: a venv built for another lerobot is upgraded, not trusted
LEROBOT_STAMP   = $(LEROBOT_VENV)/.lerobot-$(LEROBOT_VERSION)-installed

.PHONY: demo test bench lint venv clean-venv lerobot-venv

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml Makefile | $(PY)
	$(PIP) install -q --upgrade pip setuptools wheel
	$(PIP) install -q $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) "$(TORCH_SPEC)"
	$(PIP) install -q -e '.[dev,ray,ros]'
	@# sam2 declares torchvision, which kerchief does not need and which cannot sit beside the CPU
	@# torch here: install its real dependencies, then sam2 itself without them.
	$(PIP) install -q "hydra-core>=1.3.2" "iopath>=0.1.10"
	SAM2_BUILD_CUDA=0 $(PIP) install -q --no-build-isolation --no-deps "sam2==1.1.0"
	@# pyrealsense2 (extra "realsense") has wheels for few platforms: its tests skip without it.
	$(PIP) install -q "pyrealsense2>=2.55" || echo "note: pyrealsense2 not installed; RealSense tests will skip"
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/kerchief demo

# Best effort: without a Python >= 3.12, or when lerobot cannot be installed, `make test` goes on
# and the compatibility and training tests skip, saying why (KERCHIEF_LEROBOT_SKIP).
$(LEROBOT_STAMP):
	@if [ -z "$(LEROBOT_PYTHON)" ]; then \
	  echo "note: no Python >= 3.12 found (PATH or pyenv); the lerobot compatibility and training tests will skip"; \
	elif $(LEROBOT_PYTHON) -m venv $(LEROBOT_VENV) && \
	     $(LEROBOT_VENV)/bin/python -m pip install -q $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) $(LEROBOT_TORCH) && \
	     $(LEROBOT_VENV)/bin/python -m pip install -q "$(LEROBOT_SPEC)"; then \
	  touch $(LEROBOT_STAMP); \
	else echo "note: could not install lerobot into $(LEROBOT_VENV); its compatibility and training tests will skip"; fi

lerobot-venv: $(LEROBOT_STAMP)

test: $(STAMP) $(LEROBOT_STAMP)
	@if [ -f $(LEROBOT_STAMP) ]; then \
	  export KERCHIEF_LEROBOT_PYTHON=$(abspath $(LEROBOT_VENV))/bin/python; \
	elif [ -z "$(LEROBOT_PYTHON)" ]; then \
	  export KERCHIEF_LEROBOT_SKIP="no Python >= 3.12 on PATH or in pyenv (make LEROBOT_PYTHON=...)"; \
	else export KERCHIEF_LEROBOT_SKIP="lerobot could not be installed with $(LEROBOT_PYTHON)"; fi; \
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) bench/run_all.py

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(VENV)/bin/ruff format --check src tests bench
	@# the data-flow layers (pyproject.toml [tool.importlinter]): no module imports upward
	$(VENV)/bin/lint-imports

clean-venv:
	rm -rf $(VENV)
