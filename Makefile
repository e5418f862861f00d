# Quick start (README): `make demo` runs the main job, `make test` the whole test suite.
# Both create a local virtual environment in .venv and install lapjax into it first.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: demo test install install-dev bench notebooks clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

install: $(BIN)/python
	$(BIN)/pip install -q -e .

install-dev: $(BIN)/python
	$(BIN)/pip install -q -e '.[dev]'

demo: install
	$(BIN)/lapjax demo --out runs/demo

test: install-dev
	MPLBACKEND=Agg $(BIN)/python -m pytest -q -n 2 --dist loadfile

bench: install
	$(BIN)/lapjax bench planner
	$(BIN)/lapjax bench env
	$(BIN)/lapjax bench learner

# re-executes every notebooks/*.ipynb at full scale on a Jupyter kernel, outputs in place
# (each states its scale, machine and wall time in its first cell; figures in runs/notebooks)
notebooks: install-dev
	$(BIN)/python notebooks/execute.py

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
