# The two commands of the quick start. Each creates .venv when it is missing and installs the
# exact versions of the lock (requirements/*.txt, made by `make lock` from pyproject.toml).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
PIP_VERSION := 26.3.1
PIP_TOOLS_VERSION := 7.7.0
LOCK_CORE := requirements/core.txt
LOCK_TEST := requirements/test.txt

.PHONY: demo test test-latest lint typecheck bench clean chromium lock

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q pip==$(PIP_VERSION)

# The demo needs the core dependencies only; the test set is a superset at the same versions,
# so a current test install serves the demo as it is.
$(VENV)/.installed: $(LOCK_CORE) pyproject.toml | $(BIN)/python
	@if [ -f $(VENV)/.installed-test ] && [ $(VENV)/.installed-test -nt $(LOCK_TEST) ] \
	  && [ $(VENV)/.installed-test -nt pyproject.toml ]; then :; else \
	  $(BIN)/python -m pip install -q -r $(LOCK_CORE) && $(BIN)/python -m pip install -q --no-deps -e .; fi
	touch $@

$(VENV)/.installed-test: $(LOCK_TEST) pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -r $(LOCK_TEST)
	$(BIN)/python -m pip install -q --no-deps -e .
	$(BIN)/python -m harvestbench.environment sync $(LOCK_TEST)
	touch $(VENV)/.installed $@

demo: $(VENV)/.installed
	$(BIN)/harvestbench demo

lint: $(VENV)/.installed-test
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

typecheck: $(VENV)/.installed-test
	$(BIN)/mypy src

# The HTML report test opens report.html in Debian's Chromium; install it when it is missing.
chromium:
	@command -v chromium >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq chromium >/dev/null; }

# The suite runs on PYTEST_WORKERS processes (pytest-xdist), a test file to a worker (module
# fixtures such as a Ray instance stay in one process).
PYTEST_WORKERS ?= 2
test: lint typecheck chromium
	HARVESTBENCH_LOCK=$(LOCK_TEST) $(BIN)/python -m pytest -n $(PYTEST_WORKERS) --dist loadfile

# The newest releases of everything (torch stays at the CPU build), in a venv of its own: an
# upstream change shows up here as a named failure. Not part of CI, which must not depend on the day.
LATEST := .venv-latest
test-latest: chromium
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install -q --upgrade pip
	$(LATEST)/bin/python -m pip install -q torch==2.13.0
	$(LATEST)/bin/python -m pip install -q --upgrade --upgrade-strategy eager -c requirements/torch-cpu.in \
	  -e '.[test,perception,ray]'
	@echo "newer than the lock:"; $(LATEST)/bin/python -m harvestbench.environment diff $(LOCK_TEST) || true
	$(LATEST)/bin/ruff check src tests benchmarks
	$(LATEST)/bin/ruff format --check src tests benchmarks
	$(LATEST)/bin/mypy src
	$(LATEST)/bin/python -m pytest -n $(PYTEST_WORKERS) --dist loadfile \
	  --deselect tests/test_environment.py::test_installed_set_is_the_lock

# Refresh the lock from pyproject.toml (newest releases that fit its ranges, torch at the CPU build).
LOCKENV := .venv-lock
lock:
	@test -x $(LOCKENV)/bin/pip-compile || { $(PYTHON) -m venv $(LOCKENV) && \
	  $(LOCKENV)/bin/python -m pip install -q pip==$(PIP_VERSION) pip-tools==$(PIP_TOOLS_VERSION); }
	$(LOCKENV)/bin/pip-compile -q --upgrade --strip-extras --no-emit-index-url --no-emit-find-links --allow-unsafe \
	  --extra test --extra perception --extra ray -c requirements/torch-cpu.in -o $(LOCK_TEST) pyproject.toml
	$(LOCKENV)/bin/pip-compile -q --upgrade --strip-extras --no-emit-index-url --no-emit-find-links --allow-unsafe \
	  -c $(LOCK_TEST) -o $(LOCK_CORE) pyproject.toml

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) $(LATEST) $(LOCKENV) runs .pytest_cache .mypy_cache .ruff_cache
