# Two commands on a fresh machine with Python 3.11 and make:
#   make run    set up, then run the paper's Figure-4 experiment on MuJoCo
#   make test   set up, then lint and run the test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
CONFIG ?= configs/paper/fig4.yaml

.PHONY: setup run paper test lint bench lock clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade "pip>=24"

# (Re)install every time: the strict editable install exposes new modules to
# mypy/pyright only after a reinstall, and the pinned lock keeps it reproducible.
setup: $(BIN)/python
	$(BIN)/python -m pip install --quiet -c requirements.lock \
		--config-settings editable_mode=strict -e ".[dev]"

run: setup
	$(BIN)/casml run $(CONFIG)

paper: setup
	for c in configs/paper/*.yaml; do $(BIN)/casml run $$c || exit 1; done

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy

test: lint
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python bench/run_all.py

lock: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	$(BIN)/python -m pip freeze --exclude-editable --exclude casml > requirements.lock

clean:
	rm -rf $(VENV) build *.egg-info
