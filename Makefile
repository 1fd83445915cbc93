# Set-up and the main commands. Everything runs from a project-local virtual environment.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test lint clean

CONSTRAINTS := constraints-cpu.txt

$(STAMP): pyproject.toml $(CONSTRAINTS)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first, the CPU build of 2.13.0 (constraints-cpu.txt; a newer or unpinned torch would
	# be a multi-GB CUDA build). No local CPU wheel? PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu make
	$(BIN)/pip install --quiet -c $(CONSTRAINTS) torch
	$(BIN)/pip install --quiet -c $(CONSTRAINTS) -e ".[test,plots,training,scale]"
	touch $(STAMP)

## run: the main job - one episode on the default scenario, a GIF, a picture and the metrics
run: $(STAMP)
	$(BIN)/kilo-env run --out out

## test: lint and the whole test suite
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
