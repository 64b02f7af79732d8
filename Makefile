# Two commands do everything on a fresh machine: `make demo` and `make test`.
# Each makes the virtual environment on first use; torch is pinned through constraints.txt
# so pip takes the CPU build instead of several GB of CUDA wheels.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint format bench clean-venv

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m shaprl_ray demo

test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_ARGS)

# The tests that neither train agents nor start Ray (a minute or two).
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(PYTEST_ARGS)

# What CI checks before the tests (.ci/run): lint, formatting and types, on the whole tree.
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

bench: $(STAMP)
	$(PY) benchmarks/bench_twins.py
	$(PY) benchmarks/bench_overhead.py
	$(PY) benchmarks/bench_concurrency.py
	$(PY) benchmarks/bench_scheduling.py
	$(PY) benchmarks/bench_driver_memory.py
	$(PY) benchmarks/bench_analysis.py
	$(PY) benchmarks/bench_core_hours.py

clean-venv:
	rm -rf $(VENV)
