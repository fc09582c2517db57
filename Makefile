# One-command entry points. Each target creates .venv if it is missing.
# torch: by default the CPU build, torch==2.13.0+cpu, from the configured indexes / find-links if they
# have it, else from TORCH_CPU_INDEX (plain PyPI only has the multi-GB CUDA build on Linux). On GPU boxes
# set TORCH_SPEC, e.g. `make venv TORCH_SPEC="torch==2.13.0 --index-url <your CUDA index>"`.
PYTHON ?= python3
VENV   ?= .venv
TORCH_CPU ?= torch==2.13.0+cpu
TORCH_CPU_INDEX ?= https://download.pytorch.org/whl/cpu
TORCH_SPEC ?=
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: venv demo test test-slow lint bench reproduce clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
ifeq ($(strip $(TORCH_SPEC)),)
	$(PY) -m pip install -q "$(TORCH_CPU)" 2>/dev/null || \
	  $(PY) -m pip install -q "$(TORCH_CPU)" --extra-index-url $(TORCH_CPU_INDEX)
else
	$(PY) -m pip install -q $(TORCH_SPEC)
endif
	$(PY) -m pip install -q -e ".[dev]"
	touch $@

venv: $(VENV)/.installed

## demo: generate the embedded dataset (cached) and run the main job on it.
demo: venv
	$(PY) -m ems_lightning synth

## test: the whole (non-slow) test suite; CI runs exactly this.
test: venv
	$(PY) -m pytest -q $(PYTEST_ARGS)

## reproduce: train the three networks (and two FiberEnder ablations) and rerun every table of the paper (cpu preset) -> docs/results.md
reproduce: venv
	PYTHON=$(PY) tools/reproduce.sh cpu

test-slow: venv
	$(PY) -m pytest -q -m slow $(PYTEST_ARGS)

lint: venv
	$(PY) -m ruff check .

bench: venv
	$(PY) tools/bench_synth.py
	$(PY) tools/bench_gabor.py
	$(PY) tools/measure_dataset.py

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache
