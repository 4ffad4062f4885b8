# Two entry points, both self-contained on a fresh machine with Python >= 3.11:
#   make demo   set up .venv and run the paper-example swarm
#   make test   set up .venv and run lint, types, the docs build and the whole test suite
# The development toolchain is locked (requirements/dev.lock, made by make lock); the
# runtime dependencies stay ranges in pyproject.toml. make test-latest tries the newest
# releases those ranges allow, in a venv of its own.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LOCK := requirements/dev.lock
LATEST := .venv-latest

.PHONY: demo test lint docs setup clean fast lock test-latest

# The build backend comes from the lock too (no build isolation): nothing unpinned is installed.
$(STAMP): pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -c $(LOCK) pip setuptools uv
	$(BIN)/pip install --quiet --no-build-isolation -c $(LOCK) -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/fdo swarm up examples/paper.toml --out runs/paper

# Optional: the per-sample modules compiled with mypyc (fdo/compiled.py), about a minute.
fast: $(STAMP)
	$(BIN)/fdo compiled build

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m tools.typecheck
	$(BIN)/python -m tools.check_words
	$(BIN)/python -m tools.layers

# The API reference and docs/*.md as one site (Sphinx, numpydoc, MyST), offline, every warning an
# error: a docstring that does not render fails the build. Open build/docs/index.html.
docs: $(STAMP)
	$(BIN)/sphinx-build -W -q -b html docs build/docs

# FDO_COMPILED=0: the suite tests the pure-Python modules whatever a local make fast left
# behind (tests/test_compiled.py makes and tests a compiled build of its own).
test: lint docs
	FDO_COMPILED=0 $(BIN)/pytest

# Refresh the lock to the newest releases pyproject.toml allows (then run make test).
lock: $(STAMP)
	$(BIN)/uv pip compile --universal --python-version 3.11 --upgrade --quiet \
		pyproject.toml requirements/tools.in --extra dev -o $(LOCK)

# Drift by name: the newest allowed releases, unlocked, through lint, types and the unit tests
# (no swarms of processes), when they differ from the lock (tools/same_as_lock.py names what
# differs; the same versions are what make test tests). Reported, not blocking.
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/pip install --quiet --upgrade pip
	$(LATEST)/bin/pip install --quiet --upgrade -e '.[dev]'
	@$(LATEST)/bin/pip list --format=freeze | grep -iE '^(numpy|scipy|mypy|ruff|pytest|eclipse-zenoh|typer)=' | tr '\n' ' '; echo
	@if $(LATEST)/bin/python -m tools.same_as_lock $(LOCK); then \
		echo "test-latest: the newest allowed releases are the locked ones, which make test tests"; \
	else \
		set -e; \
		$(LATEST)/bin/ruff check .; \
		$(LATEST)/bin/ruff format --check .; \
		$(LATEST)/bin/python -m tools.typecheck; \
		FDO_COMPILED=0 $(LATEST)/bin/pytest -q -m 'not slow and not netns and not docker'; \
	fi

clean:
	rm -rf $(VENV) $(LATEST) runs
