# heli3dof: the two commands of the README, and the steps they are made of.
# Everything installs into .venv from pinned versions (pyproject.toml + constraints.txt).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint typecheck fmu clean

demo: $(STAMP)
	$(BIN)/heli3dof demo

test: $(STAMP)
	$(BIN)/heli3dof build-fmu
	$(BIN)/ruff check orchestrator tests benchmarks
	$(BIN)/lint-imports
	$(BIN)/mypy
	$(BIN)/pytest

fmu: $(STAMP)
	$(BIN)/heli3dof build-fmu

lint: $(STAMP)
	$(BIN)/ruff check orchestrator tests benchmarks
	$(BIN)/lint-imports

typecheck: $(STAMP)
	$(BIN)/mypy

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev,lmi]"
	touch $(STAMP)

clean:
	rm -rf build results
