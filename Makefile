# Two entry points, both self-contained on a fresh machine with Python >= 3.11:
#   make demo   set up .venv and run the paper-example swarm
#   make test   set up .venv and run lint, types and the whole test suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint setup clean fast

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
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
	$(BIN)/mypy

# FDO_COMPILED=0: the suite tests the pure-Python modules whatever a local make fast left
# behind (tests/test_compiled.py makes and tests a compiled build of its own).
test: lint
	FDO_COMPILED=0 $(BIN)/pytest

clean:
	rm -rf $(VENV) runs
