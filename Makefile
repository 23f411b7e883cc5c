# Two entry points for a fresh machine with Python >= 3.11: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench lint typecheck clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/exotutor serve --demo

test: $(STAMP)
	$(BIN)/ruff check controller backend sessions tests benchmarks
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python -m benchmarks

lint: $(STAMP)
	$(BIN)/ruff check controller backend sessions tests benchmarks
	$(BIN)/ruff format --check controller backend sessions tests benchmarks
	$(MAKE) typecheck

typecheck: $(STAMP)
	$(BIN)/mypy controller sessions

clean:
	rm -rf $(VENV) build *.egg-info
