# Two commands on a fresh machine with Python 3.11 and make:
#   make run    set up, then run the paper's Figure-4 experiment on MuJoCo
#   make test   set up, then lint and run the test suite
# The other targets (test-fast, lint, docs, paper, bench, benchmarks, viewer-check, lock,
# clean) and the set-up's stamp files are described in docs/development.md.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
CONFIG ?= configs/paper/fig4.yaml
# The optional extras that `make test` (and lint, bench, lock) installs, one
# word each, comma-separated as pip writes them.
TEST_EXTRAS ?= dev,dask,minari,gym,lerobot,docs

# The folders whose files the strict editable install links into build/.
SOURCES := casml_core backends plugins schemas configs
# Stamps: each install runs again only when a prerequisite is newer than it.
MODULES := $(VENV)/.casml-modules
BUILD   := $(VENV)/.casml-build.stamp
RUNTIME := $(VENV)/.casml-runtime.stamp
comma   := ,
TESTENV := $(VENV)/.casml-test.$(subst $(comma),.,$(TEST_EXTRAS)).stamp
# Reinstall anyway when the link tree is gone (say, after `rm -rf build`).
LINKS   := $(if $(wildcard build/__editable__.casml-*),,FORCE)

# Not --quiet: pip's "Collecting ..." and download lines are the first set-up's
# progress (a few minutes on a new machine); a satisfied set-up prints nothing.
PIP := $(BIN)/python -m pip --disable-pip-version-check
# The build dependencies come from the venv (pinned in the lock, installed
# once), so an install needs no package index when the lock is satisfied.
# PYTHONWARNINGS hides setuptools' notice, printed on every install, that the
# link tree lives in build/ (make clean removes both).
INSTALL := PYTHONWARNINGS="$${PYTHONWARNINGS:+$$PYTHONWARNINGS,}ignore:Editable installation" \
	$(PIP) install --no-build-isolation --config-settings editable_mode=strict

.PHONY: setup run paper test test-fast lint docs docs-fast bench benchmarks viewer-check lock clean FORCE

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# pip, setuptools and wheel at the lock's versions.
$(BUILD): requirements.lock | $(BIN)/python
	$(PIP) install -c requirements.lock pip setuptools wheel
	@touch $@

# The sorted list of the package's files, rewritten only when it changed: make
# then sees a new, removed or renamed module (which the strict editable install
# must link) as a newer prerequisite, and an edited one not at all.
$(MODULES): FORCE | $(BIN)/python
	@find $(SOURCES) -name __pycache__ -prune -o -type f \( -name '*.py' -o -name py.typed \
		-o -name '*.xml' -o -name '*.urdf' -o -name '*.yaml' -o -name '*.csv' -o -name '*.npz' \) -print | LC_ALL=C sort > $@.new
	@if cmp -s $@.new $@; then rm $@.new; else mv $@.new $@; fi

# The package and its runtime dependencies only.
$(RUNTIME): $(BUILD) pyproject.toml requirements.lock $(MODULES) $(LINKS)
	@echo "casml: installing casml and its pinned runtime dependencies into $(VENV)"
	$(INSTALL) -c requirements.lock -e .
	@touch $@

# The package with the test extras; that also satisfies the runtime set-up.
$(TESTENV): $(BUILD) pyproject.toml requirements.lock $(MODULES) $(LINKS)
	@echo "casml: installing casml with the extras $(TEST_EXTRAS) into $(VENV)"
	$(INSTALL) -c requirements.lock -e ".[$(TEST_EXTRAS)]"
	@touch $@ $(RUNTIME)

setup: $(TESTENV)

run: $(RUNTIME)
	$(BIN)/casml run $(CONFIG)

paper: $(RUNTIME)
	for c in configs/paper/*.yaml; do $(BIN)/casml run $$c || exit 1; done

lint: $(TESTENV)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy

# The documentation site (docs/conf.py), offline, every warning an error:
# `make docs` runs the gallery's examples too; `make docs-fast` (part of
# `make test`) builds the same pages without running them, which
# tests/test_docs.py does instead.
SPHINX := $(BIN)/python -m sphinx -W --keep-going -q -b html docs
docs: $(TESTENV)
	$(SPHINX) docs/_build/html

docs-fast: $(TESTENV)
	CASML_DOCS_GALLERY=0 $(SPHINX) docs/_build/fast

test: lint docs-fast
	$(BIN)/python -m pytest -q

# The suite without the tests marked slow (subprocesses, the Dask cluster,
# ten-state HMMs) on both cores.  worksteal hands each worker a contiguous half
# of the tests, so a module's shared fixtures (a finished run, a recorded data
# set) are mostly built once, and the idle worker takes tests from the busy one.
test-fast: $(TESTENV)
	$(BIN)/python -m pytest -q -m "not slow" -n 2 --dist worksteal

bench: $(TESTENV)
	$(BIN)/python bench/run_all.py

# The benchmark suite (docs/benchmarks.md): each config of configs/benchmarks/
# is one task, run niced (the machine is shared); BENCHMARKS picks some.
BENCHMARKS ?= $(sort $(wildcard configs/benchmarks/*.yaml))
benchmarks: $(TESTENV)
	for c in $(BENCHMARKS); do nice -n 10 $(BIN)/casml run $$c || exit 1; done

# A recording as a person sees it (tools/viewer_check.py, docs/figures.md): a small fig4
# run's recording served to Rerun's web viewer on 127.0.0.1, a headless-Chromium screenshot
# of each tab, checked for the views it should show.  Needs Debian's chromium package; the
# `viewer` extra (Playwright, driving that browser) is installed for it alone.  Minutes on a
# loaded machine (software WebGL), so not part of `make test`.
VIEWER_CHECK ?= results/viewer-check
VIEWERENV := $(VIEWER_CHECK)/.viewer-extra.stamp
$(VIEWERENV): $(TESTENV)
	$(INSTALL) -c requirements.lock -e ".[$(TEST_EXTRAS),viewer]"
	@mkdir -p $(@D) && touch $@
viewer-check: $(VIEWERENV)
	@command -v chromium >/dev/null || { echo "viewer-check needs chromium: apt-get install chromium"; exit 1; }
	$(BIN)/casml run $(CONFIG) --set experiment.n_instances=3 --set experiment.n_train=10 \
		--out $(VIEWER_CHECK)/run --overwrite -q
	$(BIN)/python tools/viewer_check.py $(VIEWER_CHECK)/run/recording.rrd $(VIEWER_CHECK)

# Pins what pyproject.toml newly needs and keeps the other pins;
# `make lock UPGRADE=1` moves every pin to the newest release allowed.  The lock covers the
# viewer extra too (make viewer-check installs it from the lock).
UPGRADE ?=
LOCK_FLAGS := $(if $(UPGRADE),--upgrade --upgrade-strategy eager)
lock: $(BUILD)
	$(PIP) install $(LOCK_FLAGS) pip setuptools wheel
	$(INSTALL) $(LOCK_FLAGS) -e ".[$(TEST_EXTRAS),viewer]"
	$(PIP) freeze --all --exclude-editable --exclude casml > requirements.lock.new
	mv requirements.lock.new requirements.lock

clean:
	rm -rf $(VENV) build *.egg-info dist docs/_build docs/api/generated docs/auto_examples
