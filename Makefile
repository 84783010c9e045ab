# Set-up and everyday commands. `make demo` and `make test` create .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# The torch pair that works with torchvision (needed by timm) on the reference machines.
TORCH := torch==2.14.1 torchvision==0.29.1

.PHONY: demo test lint install reproduce release-check clean

$(BIN)/.installed: pyproject.toml plugins/*/pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH)
	$(BIN)/python -m pip install -q -e ".[dev]"
	$(BIN)/python -m pip install -q -e plugins/occworlds-fsq -e plugins/occworlds-wavenet
	touch $@

install: $(BIN)/.installed

demo: $(BIN)/.installed
	$(BIN)/occworlds demo --out demo

# Two pytest-xdist workers of one thread each (tests/conftest.py), on two cores a quarter sooner than
# one process of two threads; each takes whole files, so that a module's fixtures (a trained tokenizer,
# generated scenes) are made once. `$(BIN)/python -m pytest -n 0` runs the suite in one process.
test: $(BIN)/.installed
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

# The paper's three tables at CPU scale on synthetic-v1 (docs/results.md), 3 seeds, two runs at a time
# (about 3 hours on 2 cores, docs/results.md "The budget"); rerunning continues where it stopped.
reproduce: $(BIN)/.installed
	$(BIN)/python benchmarks/reproduce.py

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# An sdist and a wheel into dist/, checked as a package index would (docs/releasing.md).
release-check: $(BIN)/.installed
	$(BIN)/python -m pip install -q ".[release]"
	rm -rf dist
	$(BIN)/python -m build --outdir dist .
	$(BIN)/twine check --strict dist/*

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache dist
