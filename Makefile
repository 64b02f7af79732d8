# Two commands do everything on a fresh machine: `make demo` and `make test`.
# Each makes the virtual environment on first use, from the lock (requirements/lock-dev.txt:
# every package at one version; requirements/compile.sh regenerates it), with the [jax] extra so
# the JAX learners (`backend = "sbx"`) and their tests run, and the [contrib] one (sb3-contrib's algorithms).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
LOCK := requirements/lock-dev.txt
# torch's build: the lock pins its release, TORCH picks the build, the CPU one unless asked
# (`make TORCH=cu126` for CUDA 12.6; its CUDA libraries are then not locked). The build comes
# from pip's own indexes where they have it (this machine's local wheel), else from PyTorch's
# index of that build: PyPI's Linux torch is the CUDA build, several GB.
TORCH ?= cpu
TORCH_REQ = torch==$(shell sed -n 's/^torch==//p' $(LOCK))+$(TORCH)

.PHONY: demo test test-fast lint format bench clean-venv

# Supported: Linux x86_64 with CPython 3.11, the one platform pybullet 3.2.7 (the lock's) has wheels
# for on PyPI; the project needs 3.11 at least (tomllib). Anywhere else the build stops here with
# one line, before it makes anything (docker/Dockerfile runs on any machine with Docker).
PLATFORM_CHECK = import platform, sys; v = sys.version_info[:2]; m = platform.system() + ' ' + platform.machine(); \
  bad = 'Python %d.%d' % v if v < (3, 11) else (m if m != 'Linux x86_64' else ''); \
  sys.exit('make: %s is not supported: shaprl-ray needs Linux x86_64 and Python 3.11 (make PYTHON=python3.11; or docker/Dockerfile)' % bad if bad else 0)

$(STAMP): pyproject.toml $(LOCK)
	@command -v $(PYTHON) >/dev/null || { echo "make: $(PYTHON) not found: shaprl-ray needs Python 3.11 (make PYTHON=/path/to/python3.11)" >&2; exit 1; }
	@$$(test -x $(PY) && echo $(PY) || echo $(PYTHON)) -c "$(PLATFORM_CHECK)"
	@$$(test -x $(PY) && echo $(PY) || echo $(PYTHON)) -c "import sys; sys.version_info[:2] > (3, 11) and print('make: note: Python %d.%d has no pybullet 3.2.7 wheel: pip compiles it from source (a C++ compiler, several minutes; untested)' % sys.version_info[:2])"
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -c $(LOCK) pip
	$(PY) -m pip install -q -c $(LOCK) '$(TORCH_REQ)' 2>/dev/null \
	  || { echo "$(TORCH_REQ): not on pip's indexes, taking PyTorch's"; \
	       $(PY) -m pip install -q -c $(LOCK) --extra-index-url https://download.pytorch.org/whl/$(TORCH) '$(TORCH_REQ)'; }
	$(PY) -m pip install -q -c $(LOCK) -e '.[dev,jax,contrib]'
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
	$(PY) benchmarks/bench_backends.py

clean-venv:
	rm -rf $(VENV)
