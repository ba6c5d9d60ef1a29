# kerchief — set-up is `make demo` and `make test` on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
PIP     = $(PY) -m pip
# The CPU build of torch that lies on these machines' disk; override with TORCH_SPEC=... elsewhere.
TORCH_SPEC ?= torch==2.13.0
STAMP   = $(VENV)/.kerchief-installed

.PHONY: demo test bench lint venv clean-venv

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml Makefile | $(PY)
	$(PIP) install -q --upgrade pip setuptools wheel
	$(PIP) install -q "$(TORCH_SPEC)"
	$(PIP) install -q -e '.[dev]'
	@# sam2 declares torchvision, which kerchief does not need and which cannot sit beside the CPU
	@# torch here: install its real dependencies, then sam2 itself without them.
	$(PIP) install -q "hydra-core>=1.3.2" "iopath>=0.1.10"
	SAM2_BUILD_CUDA=0 $(PIP) install -q --no-build-isolation --no-deps "sam2==1.1.0"
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/kerchief demo

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) bench/run_all.py

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(VENV)/bin/ruff format --check src tests bench

clean-venv:
	rm -rf $(VENV)
