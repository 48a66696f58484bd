# Two commands do everything on a fresh machine:
#   make run    -> set up .venv, then run experiment 1 on the embedded default (name server, world
#                  service, five sensor nodes, controller; mock hardware): `farm run exp1`
#   make test   -> set up .venv, then run the whole test suite (what CI runs)
# make test-quick leaves out the tests marked slow (they start processes or run for long);
# make demo runs the farm alone, five nodes replaying recordings, with its live status.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
# torch goes in before the package, so the build is yours: TORCH_SPEC picks it (any torch >= 2.2),
# from pip's configured indexes. PyPI's Linux x86_64 wheels are CUDA builds; TORCH_INDEX adds an
# index, e.g. TORCH_INDEX=https://download.pytorch.org/whl/cpu for PyTorch's CPU-only wheels.
# A torch already in .venv (a CUDA or JetPack build installed by hand) is kept.
TORCH_SPEC  ?= torch==2.13.0
TORCH_INDEX ?=
DEMO_ARGS ?= --duration 20
RUN_ARGS ?=
PYTEST_ARGS ?=

.PHONY: setup run demo test test-quick test-slow bench lint clean

$(VENV)/.installed: pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	@if $(PY) -c "import torch" 2>/dev/null; then echo "torch already in $(VENV): keeping it"; \
	 else $(PY) -m pip install --quiet $(if $(TORCH_INDEX),--extra-index-url "$(TORCH_INDEX)") "$(TORCH_SPEC)"; fi
	$(PY) -m pip install --quiet -e ".[control,train,bench,test,view]"
	touch $@

setup: $(VENV)/.installed

run: setup
	$(VENV)/bin/farm run exp1 $(RUN_ARGS)

demo: setup
	$(VENV)/bin/farm demo $(DEMO_ARGS)

test: setup
	$(PY) -m pytest -q $(PYTEST_ARGS)

test-quick: setup
	$(PY) -m pytest -q -m "not slow" $(PYTEST_ARGS)

test-slow: setup
	$(PY) -m pytest -q -m slow $(PYTEST_ARGS)

bench: setup
	$(VENV)/bin/farm bench
	$(PY) benchmarks/bench_pipeline.py
	$(PY) benchmarks/bench_serializers.py

lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
