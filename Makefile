# make demo: the main job on the built-in simulated rig, no hardware.
# make test: make lint, then the whole test suite, against the simulated bus.
# make test-fast: the inner loop: the tests not marked e2e, browser or slow, no lint.
# make lint: ruff, the import contracts (lint-imports) and the type checker (mypy).
# make stage-picture: docs/stage.png made anew from a real run of the stage.
# Each creates .venv and installs what it needs first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean browser stage-picture

$(STAMP): pyproject.toml
	$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11) and "spatialkey needs Python >= 3.11")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,demo]'
	touch $@

demo: $(STAMP)
	$(BIN)/spatialkey demo

test: lint browser
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not e2e and not browser and not slow"

# The stage's browser tests need a headless Chromium (Debian's package, never a downloaded
# build): installed here as root where apt is, else those tests skip saying how to install it.
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	  { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	    echo "make: installing chromium for the stage's browser tests" && \
	    DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
	  echo "make: no chromium; the stage's browser tests will skip (apt-get install chromium)"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/spatialkey bench

# docs/stage.png, from a real run of the stage (perform --sim --view, headless Chromium).
stage-picture: $(STAMP) browser
	$(BIN)/python -m driver.stage.picture docs/stage.png

clean:
	rm -rf $(VENV) build *.egg-info
