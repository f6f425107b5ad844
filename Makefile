# dolfinx_meshfree: `make demo` and `make test` set everything up on a fresh machine.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

# Python >= 3.12 is needed by the dolfinx 0.11 wheel: take python3.12/python3.13 from PATH if it
# runs, else from pyenv's versions directory.
PYTHON ?= $(shell for p in python3.12 python3.13 \
	$$(ls -d $${PYENV_ROOT:-$$HOME/.pyenv}/versions/3.1[23]*/bin/python3 2>/dev/null); do \
	if $$p -c 'import sys; assert sys.version_info >= (3, 12)' >/dev/null 2>&1; then echo $$p; break; fi; done)

.PHONY: venv test test-fast demo demos bench lint clean

venv: $(STAMP)

$(STAMP): requirements.txt pyproject.toml
	@if [ -z "$(PYTHON)" ]; then \
	  echo "error: Python >= 3.12 not found (tried python3.12, python3.13 and ~/.pyenv/versions)."; \
	  echo "       Install one (e.g. 'pyenv install 3.12') or run 'make PYTHON=/path/to/python3.12'."; \
	  exit 1; fi
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

lint: venv
	$(VENV)/bin/ruff check dolfinx_meshfree tests demos benchmarks

# One BLAS thread per process: the two pytest-xdist workers (and the two MPI ranks) already
# use both cores, and threaded OpenBLAS oversubscribing them made batched matmuls up to 100x
# slower under load.
# `make test RANKS=3`: the MPI part on 3 ranks (oversubscribed on 2 cores: slower)
RANKS ?= 2
test: venv lint
	cd tests && OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 \
	  ../$(PY) -m pytest -q -x -n 2 --dist loadfile --durations=15 .
	cd tests && OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 \
	  ../$(VENV)/bin/mpiexec -n $(RANKS) ../$(PY) -m pytest -q -x -p no:cacheprovider .

demo: venv
	$(PY) demos/demo_poisson_layer.py

demos: venv
	for d in demos/demo_*.py; do echo "== $$d"; $(PY) $$d || exit 1; done

bench: venv
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) results .pytest_cache
