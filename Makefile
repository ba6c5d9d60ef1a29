# kerchief — set-up is `make demo` and `make test` on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
PIP     = $(PY) -m pip
# The CPU build of torch that lies on these machines' disk; override with TORCH_SPEC=... elsewhere.
TORCH_SPEC ?= torch==2.13.0
STAMP   = $(VENV)/.kerchief-installed
# lerobot (for the export compatibility test) needs Python >= 3.12 and its own torch.
LEROBOT_VENV   ?= .venv-lerobot
# (a pyenv shim named python3.12 may exist yet not run, so the candidate must run)
LEROBOT_PYTHON ?= $(shell python3.12 -c 'import sys; print(sys.executable)' 2>/dev/null || echo /root/.pyenv/versions/3.12.1/bin/python)
LEROBOT_STAMP   = $(LEROBOT_VENV)/.lerobot-installed

.PHONY: demo test bench lint venv clean-venv lerobot-venv

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml Makefile | $(PY)
	$(PIP) install -q --upgrade pip setuptools wheel
	$(PIP) install -q "$(TORCH_SPEC)"
	$(PIP) install -q -e '.[dev,ray]'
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

$(LEROBOT_STAMP):
	$(LEROBOT_PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/python -m pip install -q "lerobot[dataset]==0.6.1"
	touch $(LEROBOT_STAMP)

lerobot-venv: $(LEROBOT_STAMP)

test: $(STAMP) $(LEROBOT_STAMP)
	KERCHIEF_LEROBOT_PYTHON=$(abspath $(LEROBOT_VENV))/bin/python $(PY) -m pytest -q

bench: $(STAMP)
	$(PY) bench/run_all.py

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(VENV)/bin/ruff format --check src tests bench

clean-venv:
	rm -rf $(VENV)
