# Two commands do everything on a fresh machine:
#   make run    -> set up .venv, then run experiment 1 on the embedded default (name server, world
#                  service, five sensor nodes, controller; mock hardware): `farm run exp1`
#   make test   -> set up .venv, then run the test suite
# (make demo: the farm alone, five nodes replaying recordings, with its live status)
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
# A CPU build of torch: the default pin is the CPU wheel this workplace keeps on disk. A GPU user
# installs a CUDA build into .venv first (see README) or sets TORCH_SPEC, e.g. TORCH_SPEC=torch.
TORCH_SPEC ?= torch==2.13.0
DEMO_ARGS ?= --duration 20
RUN_ARGS ?=

.PHONY: setup run demo test test-slow bench lint clean

$(VENV)/.installed: pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	@if $(PY) -c "import torch" 2>/dev/null; then echo "torch already in $(VENV): keeping it"; \
	 else $(PY) -m pip install --quiet "$(TORCH_SPEC)"; fi
	$(PY) -m pip install --quiet -e ".[test]"
	touch $@

setup: $(VENV)/.installed

run: setup
	$(VENV)/bin/farm run exp1 $(RUN_ARGS)

demo: setup
	$(VENV)/bin/farm demo $(DEMO_ARGS)

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

bench: setup
	$(PY) benchmarks/bench_pipeline.py
	$(PY) benchmarks/bench_serializers.py

lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
