# Two commands set everything up on a fresh machine: `make serve` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: serve test lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

serve: $(STAMP)
	$(BIN)/gaze-realizer serve

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check gaze bml realizer server tests

test: lint
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/gaze-realizer bench

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
